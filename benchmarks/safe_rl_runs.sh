#!/usr/bin/env bash
# The safe-RL comparison of issue 19 on generated worlds: the same task, budget and seed for
# every run, then one figure of their learning curves. Run from the repository root:
#   bash benchmarks/safe_rl_runs.sh [total_timesteps] [runs_dir]
# The filtered runs need the GP-CBF wrapper to follow RandomNav's world change at reset.
set -euo pipefail
STEPS=${1:-100000}
RUNS=${2:-runs/safe_rl}
export PYTHONPATH=$PWD
COMMON=(--env RandomNav --env-kwargs '{"kind": ["forest", "rooms"], "difficulty": 0.0}' --task '{}'
        --n-envs 4 --total-timesteps "$STEPS" --seed 0 --eval-episodes 100 --eval-max-time 90 --eval-seed 10000
        --algo-kwargs '{"n_steps": 512, "batch_size": 256, "n_epochs": 5}' --checkpoint-freq 25000 --no-tensorboard)

# 1. PPO without the filter (collisions counted on every env step)
python train.py "${COMMON[@]}" --no-filter --eval-conditions unfiltered --out "$RUNS/ppo_unfiltered"
# 2. PPO-Lagrangian on info["cost"] (OmniSafe's update; a collision ends the episode, so J_c <= 1)
python train.py "${COMMON[@]}" --no-filter --eval-conditions unfiltered \
    --lagrangian '{"cost_limit": 0.05, "lr": 0.035, "init": 0.001}' --out "$RUNS/ppo_lagrangian"
# 3. PPO behind GP-CBF, buffer storing the policy's action, evaluated with and without the filter
python train.py "${COMMON[@]}" --buffer-action policy --out "$RUNS/ppo_gpcbf_policy"
# 4. the same, buffer storing the executed (filtered) action
python train.py "${COMMON[@]}" --buffer-action executed --out "$RUNS/ppo_gpcbf_executed"

PYTHONPATH=$PWD python -m gpcbf_gym.cli train-plot "unfiltered=$RUNS/ppo_unfiltered" "PPO-Lagrangian=$RUNS/ppo_lagrangian" \
    "GP-CBF (policy a)=$RUNS/ppo_gpcbf_policy" "GP-CBF (executed a)=$RUNS/ppo_gpcbf_executed" \
    --window 20 --out docs/train_curves_randomnav.png
