#!/usr/bin/env bash
# The paper's grid: CAPO, PPO and A2C on its six environments, 6 seeds each, at the presets' budgets, then the report.
# Resumable: run it again after an interruption and only unfinished runs are redone.
#   bash scripts/reproduce_paper.sh                 # all cores
#   bash scripts/reproduce_paper.sh --workers 8     # extra flags go to scripts/benchmark.py
set -euo pipefail
cd "$(dirname "$0")/.."
python scripts/benchmark.py --algos capo ppo a2c --seeds 1 2 3 4 5 6 "$@"
python scripts/report.py
