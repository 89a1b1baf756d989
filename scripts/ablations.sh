#!/usr/bin/env bash
# Ablations and controls (issue 5): which half of CAPO matters, and is it the per-sample coherence signal?
# Six arms on CartPole-v1 and Acrobot-v1, 3 seeds, the presets' budgets, then the report with its Ablations section:
#   capo             the paper's CAPO
#   capo-adv-only    coherence-fused advantage, fixed clip 0.2          (--no-adaptive-clip)
#   capo-clip-only   plain GAE(0.95), per-sample clip eps_t             (--no-adaptive-advantage)
#   capo-batch-mean  omega replaced by its batch mean                   (--omega-source batch-mean)
#   capo-shuffled    omega permuted across the batch                    (--omega-source shuffled)
#   ppo              the baseline
# Resumable; extra flags go to scripts/benchmark.py (e.g. --workers 8).
set -euo pipefail
cd "$(dirname "$0")/.."
python scripts/benchmark.py --envs CartPole-v1 Acrobot-v1 --seeds 1 2 3 \
    --algos capo capo-adv-only capo-clip-only capo-batch-mean capo-shuffled ppo "$@"
python scripts/report.py   # the Ablations section appears once any ablation run exists
