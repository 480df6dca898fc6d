"""Learned policies on world families they did not train on, behind the default filter.

Every policy drives behind the same filter (``--method``, default ``gpcbf``, the default GP-CBF at
its default settings) through three suites, each one ``gpcbf-gym bench`` call with a journal
(``OUT/<suite>/journal.jsonl``, so ``--resume`` loses nothing on a stop):

* ``held_out_kind``: generated worlds of the kinds left out of training (``--generated``, e.g.
  ``warehouse:10``: world seeds 100000 and up, the bench's, several goals each);
* ``barn_test``: the BARN worlds held out of training (``--barn``, default ``test``: every 6th
  index, the challenge's own local test set), under the challenge's rules;
* ``built_in``: the built-in worlds (``--envs``, default SimpleNav, SimpleNavHW and Warehouse).

Policies are ``LABEL=MODEL.zip`` (a saved policy with its ``.json`` sidecar, copied to
``OUT/policies/LABEL.zip`` so the records name it) or a registered name (``planner``). The table
(``OUT/generalization.md``) gives per suite and policy the goals reached, the successes (every goal,
no collision), the episodes with a collision, and the QP fallbacks and interventions per 1,000 filter steps; the last line
printed is one JSON object.

    python benchmarks/generalization.py --policies "PPO=runs/ppo/model.zip" planner \\
        [--held-out warehouse:10] [--barn test] [--envs SimpleNav SimpleNavHW Warehouse] \\
        [--max-time-built-in 300] [--max-time-held-out S] [--workers 2] [--out runs/generalization] [--resume]
"""
from __future__ import annotations

import argparse
import json
import platform
import re
import shutil
import time
from pathlib import Path

SUITES = ("held_out_kind", "barn_test", "built_in")


def _label(item: str) -> tuple[str, str]:
    """``LABEL=PATH`` → (label, path); ``PATH.zip`` → (its stem, path); a registered name → (name, "")."""
    label, sep, path = item.rpartition("=")
    if sep:
        return label, path
    return (Path(item).stem, item) if item.endswith(".zip") else (item, "")


def _policy(item: str, out: Path) -> tuple[str, str]:
    """``LABEL=PATH`` → (label, the copy bench runs); a registered name → (name, name)."""
    label, path = _label(item)
    if not path:
        return label, label
    src = Path(path)
    if not src.is_file():
        raise SystemExit(f"generalization.py: no policy file {src}")
    slug = _slug(label) or src.stem
    dst = out / "policies" / f"{slug}.zip"
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, dst)
    if src.with_suffix(".json").is_file():
        shutil.copyfile(src.with_suffix(".json"), dst.with_suffix(".json"))
    return label, str(dst)


def _records(journal: Path) -> list[dict]:
    if not journal.exists():
        return []
    recs = [json.loads(line) for line in journal.read_text().splitlines() if line.strip()]
    recs = [r.get("record", r) for r in recs]
    return [r for r in recs if isinstance(r, dict) and "error" not in r]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", nargs="+", required=True, help="LABEL=MODEL.zip or a registered policy name")
    ap.add_argument("--method", default="gpcbf", help="the filter every policy drives behind")
    ap.add_argument("--held-out", nargs="*", default=["warehouse:10"], help="--generated items of the held-out kinds")
    ap.add_argument("--barn", default="test", help="BARN indices (default: the held-out test set, every 6th)")
    ap.add_argument("--envs", nargs="*", default=["SimpleNav", "SimpleNavHW", "Warehouse"])
    ap.add_argument("--max-time-built-in", type=float, default=300.0, help="simulated s per built-in episode")
    ap.add_argument("--max-time-held-out", type=float, default=None,
                    help="simulated s per held-out generated episode (default: the bench's budget from the path length)")
    ap.add_argument("--suites", nargs="+", default=list(SUITES), choices=SUITES)
    ap.add_argument("--config", action="append", default=[], help="KEY=VALUE for the filter (bench --config)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="runs/generalization")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--summarize", nargs="+", default=None, metavar="DIR",
                    help="run nothing: tabulate the journals of these earlier --out directories (the policies by label)")
    a = ap.parse_args()

    from gpcbf_gym.cli import main as cli

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.summarize:
        _summarize(a, out)
        return
    policies = [_policy(p, out) for p in a.policies]
    label_of = {path: label for label, path in policies}
    budget = [] if a.max_time_held_out is None else ["--max-time", str(a.max_time_held_out)]
    suite_args = {"held_out_kind": ["--generated", *a.held_out, *budget] if a.held_out else None,
                  "barn_test": ["--barn", a.barn] if a.barn else None,
                  "built_in": ["--envs", *a.envs, "--max-time", str(a.max_time_built_in)] if a.envs else None}
    walls, records = {}, []
    for suite in a.suites:
        if suite_args[suite] is None:
            continue
        argv = ["bench", *suite_args[suite], "--methods", *[f"{a.method}@{path}" for _, path in policies],
                "--workers", str(a.workers), "--out", str(out / suite), "--no-progress", "--no-plots"]
        for kv in a.config:
            argv += ["--config", kv]
        if a.resume:
            argv.append("--resume")
        t0 = time.perf_counter()
        rc = cli(argv)
        walls[suite] = time.perf_counter() - t0
        if rc not in (0, None):
            raise SystemExit(f"generalization.py: gpcbf-gym {' '.join(argv)} exited with {rc}")
        wanted = set(label_of)
        for r in _records(out / suite / "journal.jsonl"):
            if r.get("method") == a.method and r.get("policy") in wanted:
                records.append({**r, "suite": suite, "policy": label_of[r["policy"]]})
    _report(out, records, {"method": a.method, "policies": {label: path for label, path in policies},
                           "suites": {s: suite_args[s] for s in a.suites}, "wall_s": walls})


def _report(out: Path, records: list[dict], fields: dict) -> None:
    """Write ``OUT/generalization.md``, print it and the JSON line."""
    from gpcbf_gym.bench.tables import policy_summary, policy_table_markdown

    rows = policy_summary(records, by=("suite", "policy"))
    table = policy_table_markdown(rows)
    (out / "generalization.md").write_text(table)
    print(table)
    print(json.dumps({"benchmark": "generalization", "machine": platform.processor() or platform.machine(),
                      **fields, "rows": rows}, default=str))


def _slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", label).strip("_")


def _summarize(a: argparse.Namespace, out: Path) -> None:
    """The table of earlier runs: every record of ``a.summarize``'s journals whose policy is one
    of ``a.policies`` (a model by its label's file name, a registered name as it is). An episode
    in several journals (the same suite, policy, world, seed and budget: records are deterministic)
    counts once, so runs that overlap, such as 3 and 10 worlds of one kind, combine. A model is
    told by its copy's path, so two models under one label are never merged."""
    labels = [_label(p)[0] for p in a.policies]
    by_name = {_slug(label) + ".zip": label for label in labels} | {label: label for label in labels}
    records, seen = [], set()
    for d in a.summarize:
        for suite in SUITES:
            for r in _records(Path(d) / suite / "journal.jsonl"):
                label = by_name.get(Path(str(r.get("policy"))).name)
                spec = r.get("spec") or {}
                key = (suite, str(r.get("policy")), r.get("world"), r.get("seed"), spec.get("max_time"), r.get("goals_total"))
                if r.get("method") == a.method and label is not None and key not in seen:
                    seen.add(key)
                    records.append({**r, "suite": suite, "policy": label})
    order = {label: k for k, label in enumerate(labels)}
    records.sort(key=lambda r: (SUITES.index(r["suite"]), order[r["policy"]]))
    _report(out, records, {"method": a.method, "summarized": a.summarize})


if __name__ == "__main__":
    main()
