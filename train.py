#!/usr/bin/env python
"""Train a navigation policy with stable-baselines3 behind the GP-CBF safety filter.

Same options as ``gpcbf-gym train`` (see ``python train.py --help``), e.g.::

    python train.py --total-timesteps 50000 --out runs/ppo_filtered
    python train.py --total-timesteps 50000 --no-filter --out runs/ppo_unfiltered
"""
from gpcbf_gym.cli.train import main

if __name__ == "__main__":
    raise SystemExit(main())
