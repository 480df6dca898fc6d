"""``python tests/_without_extras.py ARGS...``: ``gpcbf-gym ARGS...`` as a base install
(``pip install -e .``, no extras) sees it: every optional extra's package fails to import.
``--each '[["--version"], ["run", "--help"]]'`` runs several commands in one process and prints
their exit statuses, stdout and stderr as one JSON line."""
import contextlib
import importlib.abc
import io
import json
import sys

#: the top-level packages of the extras (train, ros, cluster, video, hj, docs)
OPTIONAL = {"torch", "stable_baselines3", "tensorboard", "rclpy", "rosbags", "ray", "moviepy", "hj_reachability",
            "flax", "pdoc", "sensor_msgs", "nav_msgs", "geometry_msgs"}


class BlockExtras(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in OPTIONAL:
            raise ModuleNotFoundError(f"No module named {name!r}")
        return None


if __name__ == "__main__":
    sys.meta_path.insert(0, BlockExtras())
    from gpcbf_gym.cli import main

    if sys.argv[1:2] != ["--each"]:
        sys.exit(main(sys.argv[1:]))
    results = []
    for argv in json.loads(sys.argv[2]):
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(argv)
            except SystemExit as exc:  # --help and --version exit
                code = exc.code
        results.append({"argv": argv, "code": code, "stdout": out.getvalue(), "stderr": err.getvalue()})
    print(json.dumps(results))
