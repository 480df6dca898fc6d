#!/usr/bin/env bash
# The safe-RL comparison on generated worlds: the same task, budget and seed for
# every run, then one figure of their learning curves and the table. Run from the repository root:
#   bash benchmarks/safe_rl_runs.sh [total_timesteps] [runs_dir]
# Evaluation worlds are RandomNav seeds 10000 and up; training draws its worlds from seeds 0-3.
set -euo pipefail
STEPS=${1:-100000}
RUNS=${2:-runs/safe_rl}
export PYTHONPATH=$PWD
COMMON=(--env RandomNav --env-kwargs '{"kind": ["forest", "rooms"], "difficulty": 0.0}' --task '{}'
        --n-envs 4 --total-timesteps "$STEPS" --seed 0 --eval-max-time 90 --eval-seed 10000
        --algo-kwargs '{"n_steps": 512, "batch_size": 256, "n_epochs": 5}' --checkpoint-freq 25000 --no-tensorboard
        --filter-method gpcbf_sound --filter-config '{"frontier_windows": 0}'  # the filter of the documented runs
        --max-episode-steps 1000)                                                   # and their 25 s episodes

# 1. PPO behind GP-CBF, buffer storing the policy's action, evaluated with and without the filter
python train.py "${COMMON[@]}" --buffer-action policy --eval-episodes 100 --out "$RUNS/ppo_gpcbf_policy"
# 2. PPO without the filter (collisions counted on every env step)
python train.py "${COMMON[@]}" --no-filter --eval-conditions unfiltered --eval-episodes 100 --out "$RUNS/ppo_unfiltered"
# 3. PPO-Lagrangian on info["cost"] (OmniSafe's update; a collision ends the episode, so J_c <= 1)
python train.py "${COMMON[@]}" --no-filter --eval-conditions unfiltered --eval-episodes 100 \
    --lagrangian '{"cost_limit": 0.05, "lr": 0.035, "init": 0.001}' --out "$RUNS/ppo_lagrangian"
# 4. PPO behind GP-CBF, buffer storing the executed (filtered) action; 30 evaluation worlds behind the filter
python train.py "${COMMON[@]}" --buffer-action executed --eval-episodes 30 --eval-conditions filtered --out "$RUNS/ppo_gpcbf_executed"
# 5. SAC behind GP-CBF at half the budget, both buffer actions; 30 evaluation worlds behind the filter
for A in policy executed; do
    python train.py "${COMMON[@]}" --algo sac --algo-kwargs '{}' --total-timesteps $((STEPS / 2)) --buffer-action $A \
        --eval-episodes 30 --eval-conditions filtered --out "$RUNS/sac_gpcbf_$A"
done

LABELS=("GP-CBF (policy a)=$RUNS/ppo_gpcbf_policy" "unfiltered=$RUNS/ppo_unfiltered"
        "PPO-Lagrangian=$RUNS/ppo_lagrangian" "GP-CBF (executed a)=$RUNS/ppo_gpcbf_executed")
python -m gpcbf_gym.cli train-plot "${LABELS[@]}" --window 20 --out docs/train_curves_randomnav.png
python benchmarks/safe_rl_table.py "${LABELS[@]}" "SAC (policy a)=$RUNS/sac_gpcbf_policy" "SAC (executed a)=$RUNS/sac_gpcbf_executed"
