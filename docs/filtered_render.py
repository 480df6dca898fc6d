"""Save one ``env.render()`` frame of a GP-CBF-filtered SimpleNav as ``docs/filtered_render.png``.

The PD controller drives toward the goals with the paper's filter settings; the frame is taken
at the first step after ``--after`` simulated seconds where the filter changes the action (so the
u_nom / u_safe previews differ), or at ``--seconds`` if it never does.

    python docs/filtered_render.py [--out docs/filtered_render.png]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym

import gpcbf_gym  # noqa: F401  (registers the envs)
from gpcbf_gym.baselines import PDController
from gpcbf_gym.wrappers import GPCBF


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("filtered_render.png"), help="output PNG")
    ap.add_argument("--seed", type=int, default=0, help="episode seed")
    ap.add_argument("--after", type=float, default=4.0, help="earliest frame time, simulated s")
    ap.add_argument("--seconds", type=float, default=30.0, help="latest frame time, simulated s")
    args = ap.parse_args()
    env = GPCBF(gym.make("gpcbf_gym/SimpleNav-v0", render_mode="rgb_array"))
    pd = PDController(env)
    obs, info = env.reset(seed=args.seed)
    for _ in range(int(args.seconds / env.unwrapped.dt)):
        obs, _, term, trunc, info = env.step(pd(obs, info))
        if term or trunc or (info["sim_time"] >= args.after and info["safety_filter"]["intervened"]):
            break
    frame = env.render()
    env.close()
    from PIL import Image

    args.out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(frame).save(args.out)
    print(f"{args.out}: t = {info['sim_time']:.2f} s, h = {info['safety_filter']['h']:+.3f}, "
          f"intervened = {info['safety_filter']['intervened']}")


if __name__ == "__main__":
    main()
