#!/usr/bin/env bash
# The paper's grid (issue 17): CAPO, PPO, A2C and the reference-PPO arms on its six environments, 10 seeds each
# (BipedalWalker-v3: capo and ppo 10, the other arms 6), at the presets' budgets, then the report.
# Resumable: run it again after an interruption and only unfinished runs are redone.
#   bash scripts/reproduce_paper.sh                 # all cores
#   bash scripts/reproduce_paper.sh --workers 8     # extra flags go to scripts/benchmark.py
set -euo pipefail
cd "$(dirname "$0")/.."
seeds10=(1 2 3 4 5 6 7 8 9 10)
python scripts/benchmark.py --envs CartPole-v1 Acrobot-v1 LunarLander-v3 MountainCarContinuous-v0 LunarLanderContinuous-v3 \
    --algos capo ppo a2c ppo+ref capo+ref --seeds "${seeds10[@]}" "$@"
python scripts/benchmark.py --envs BipedalWalker-v3 --algos capo ppo --seeds "${seeds10[@]}" "$@"
python scripts/benchmark.py --envs BipedalWalker-v3 --algos a2c ppo+ref capo+ref --seeds 1 2 3 4 5 6 "$@"
# CartPole-v1's sensitivity cells and CAPO ablations, and the batch-mean control under the reference PPO
python scripts/benchmark.py --envs CartPole-v1 --algos capo+vclip ppo+vclip capo+term ppo+term capo+term+vclip ppo+term+vclip \
    capo-adv-only capo-clip-only capo-batch-mean capo-shuffled capo-batch-mean+ref --seeds "${seeds10[@]}" "$@"
# wherever else CAPO - PPO excludes 0, RESULTS.md's completeness section lists capo-batch-mean[+ref] as missing there
python scripts/report.py
