"""The narrowest passage of each of the 300 BARN worlds: the data behind ``bench --barn``'s
difficulty breakdown, written to ``gpcbf_gym/worlds/data/barn/barn_passages.json``.

Per world, :func:`gpcbf_gym.worlds.widest_passage_radius` on ``barn_world(i)``: the radius of the
widest disk that can travel from the BARN start into the goal region (1 m around the goal), a
max-bottleneck path over 8-connected cells of the exact distance to the nearest cylinder or wall
on a ``--resolution`` grid (within ``resolution · √2 / 2`` of the continuous value). It is a
property of the data, so it is computed once and shipped; ``gpcbf_gym.worlds.barn.barn_widest_radius``
reads it. About 0.2 s per world at 0.025 m (1 min for all 300 on one core), 0.1 s at 0.05 m.

    python benchmarks/barn_passages.py [--resolution 0.025] [--out PATH] [--check]

``--check`` recomputes and compares with the shipped file instead of writing it (exit 1 on a
difference). Prints the summary (min, quartiles, median, max, the count with < 0.15 m to spare)
as one JSON object on its last line.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from gpcbf_gym.worlds import JACKAL_RADIUS, barn_world, widest_passage_radius
from gpcbf_gym.worlds.barn import BARN_WORLD_COUNT

OUT = Path(__file__).resolve().parents[1] / "gpcbf_gym" / "worlds" / "data" / "barn" / "barn_passages.json"


def compute(resolution: float) -> list[float]:
    """The widest crossing radius of every BARN world, m, rounded to 0.1 mm.

    :param resolution: the grid's cell size, m.
    """
    return [round(widest_passage_radius(barn_world(i), resolution), 4) for i in range(BARN_WORLD_COUNT)]


def summary(radii: list[float]) -> dict:
    """Min, quartiles, median, max of the radii and the count leaving < 0.15 m to spare.

    :param radii: the widest crossing radii, m.
    """
    r = np.asarray(radii)
    q1, med, q3 = np.percentile(r, [25, 50, 75])
    return {"worlds": int(r.size), "min_m": float(r.min()), "q1_m": float(q1), "median_m": float(med),
            "q3_m": float(q3), "max_m": float(r.max()),
            "spare_below_0.15_m": int(np.sum(r - JACKAL_RADIUS < 0.15))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", type=float, default=0.025, help="grid cell size, m")
    ap.add_argument("--out", type=Path, default=OUT, help="the JSON file to write")
    ap.add_argument("--check", action="store_true", help="compare with --out instead of writing it")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    radii = compute(args.resolution)
    wall = time.perf_counter() - t0
    stats = summary(radii)
    data = {
        "source": "benchmarks/barn_passages.py: gpcbf_gym.worlds.widest_passage_radius(barn_world(i), resolution_m)",
        "what": "radius of the widest disk that can travel from the BARN start into the goal region (1 m), m; "
                "max-bottleneck over 8-connected grid cells of the exact distance to the nearest cylinder or wall",
        "resolution_m": args.resolution,
        "robot_radius_m": round(JACKAL_RADIUS, 4),
        "widest_radius_m": radii,
    }
    status = 0
    if args.check:
        shipped = json.loads(args.out.read_text())
        diff = [i for i, (a, b) in enumerate(zip(radii, shipped["widest_radius_m"])) if abs(a - b) > 1e-4]
        if diff or shipped.get("resolution_m") != args.resolution:
            print(f"{args.out}: differs at worlds {diff[:20]} (resolution {shipped.get('resolution_m')})", file=sys.stderr)
            status = 1
    else:
        args.out.write_text(json.dumps(data, indent=1) + "\n")
    print(json.dumps({"benchmark": "barn_passages", "resolution_m": args.resolution, "wall_time_s": round(wall, 1),
                      **stats}))
    return status


if __name__ == "__main__":
    raise SystemExit(main())
