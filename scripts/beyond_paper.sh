#!/usr/bin/env bash
# Beyond the paper's grid, in the order the sweeps were queued: MuJoCo locomotion (issue 25), then why CAPO loses
# where it loses (issue 26): LunarLander-v3's ablations under the reference PPO, Acrobot-v1's ablations at 10 seeds,
# and PPO at CAPO's own two lambda. Resumable like reproduce_paper.sh: rerun it and only unfinished runs are done.
#   bash scripts/beyond_paper.sh --workers 2        # extra flags go to scripts/benchmark.py
# Needs the mujoco extra (pip install -e ".[mujoco]"). The MuJoCo batch-mean control is added where CAPO - PPO
# excludes 0 (RESULTS.md's MuJoCo part lists it as missing then). Last, benchmark/OMEGA.md with Hopper and HalfCheetah.
set -euo pipefail
cd "$(dirname "$0")/.."
seeds10=(1 2 3 4 5 6 7 8 9 10)
python scripts/benchmark.py --envs Hopper-v4 Walker2d-v4 HalfCheetah-v4 --algos ppo+ref capo+ref --seeds "${seeds10[@]}" "$@"
# HalfCheetah-v4's batch-mean control: at seeds 1-6 CAPO - PPO there was +107.75 [44.22, 171.28], excluding 0
python scripts/benchmark.py --envs HalfCheetah-v4 --algos capo-batch-mean+ref --seeds "${seeds10[@]}" "$@"
python scripts/benchmark.py --envs LunarLander-v3 --algos capo-adv-only+ref capo-clip-only+ref capo-shuffled+ref --seeds "${seeds10[@]}" "$@"
python scripts/benchmark.py --envs Acrobot-v1 --algos capo-adv-only capo-clip-only capo-batch-mean capo-shuffled \
    --seeds "${seeds10[@]}" --rerun-stale "$@"   # seeds 1-3 were made by an earlier capo_discrete.py
python scripts/benchmark.py --envs CartPole-v1 Acrobot-v1 LunarLander-v3 MountainCarContinuous-v0 LunarLanderContinuous-v3 \
    --algos ppo+lam85 ppo+lam97 ppo+lam85+ref ppo+lam97+ref --seeds "${seeds10[@]}" "$@"
# issue 33: the rest of CleanRL's v4 MuJoCo table (Pusher-v5: see presets.toml), HalfCheetah-v4 at n = 20 and which half
# carries its difference; Humanoid-v4, the slowest, last
python scripts/benchmark.py --envs InvertedPendulum-v4 Pusher-v5 --algos ppo+ref capo+ref --seeds "${seeds10[@]}" "$@"
# InvertedPendulum-v4's batch-mean control: at seeds 1-10 CAPO - PPO was +65.63 [32.35, 98.91], excluding 0
python scripts/benchmark.py --envs InvertedPendulum-v4 --algos capo-batch-mean+ref --seeds "${seeds10[@]}" "$@"
python scripts/benchmark.py --envs HalfCheetah-v4 --algos ppo+ref capo+ref capo-batch-mean+ref --seeds 11 12 13 14 15 16 17 18 19 20 "$@"
python scripts/benchmark.py --envs HalfCheetah-v4 --algos capo-adv-only+ref capo-clip-only+ref capo-shuffled+ref --seeds "${seeds10[@]}" "$@"
python scripts/benchmark.py --envs Humanoid-v4 --algos ppo+ref capo+ref --seeds "${seeds10[@]}" "$@"
# issue 42, in its order. First whether packing seeds is neutral for CAPO: Humanoid-v4's seeds 1-10 again, 5 seeds per
# process (scripts/packing_speed.py: 9.89 runs an hour at 5 x 2 workers against 6.19 at one seed per process), into a
# store of their own that RESULTS.md holds against the one-seed-per-process cells. Then seeds 11-20 one per process,
# as 1-10 ran (planned at n = 10, before any of them); the batch-mean control; Humanoid-v5 and Ant-v4; the two halves,
# packed only if the packing check (RESULTS.md, "Packing") finds packed and one-per-process runs alike.
seeds20=(11 12 13 14 15 16 17 18 19 20)
python scripts/benchmark.py --envs Humanoid-v4 --algos ppo+ref capo+ref --seeds "${seeds10[@]}" --seeds-per-process 5 \
    --results-dir benchmark/packed "$@"
python scripts/benchmark.py --envs Humanoid-v4 --algos ppo+ref capo+ref --seeds "${seeds20[@]}" --seeds-per-process 1 "$@"
python scripts/benchmark.py --envs Humanoid-v4 --algos capo-batch-mean+ref --seeds "${seeds10[@]}" "${seeds20[@]}" --seeds-per-process 5 "$@"
python scripts/benchmark.py --envs Humanoid-v5 Ant-v4 --algos ppo+ref capo+ref --seeds "${seeds10[@]}" --seeds-per-process 5 "$@"
# their batch-mean controls: CAPO - PPO excluded 0 on Ant-v4 at seeds 1-5 (+969.37 [384.46, 1554.28]) and on
# Humanoid-v5 at seeds 1-10 (+87.74 [11.51, 163.98])
python scripts/benchmark.py --envs Ant-v4 Humanoid-v5 --algos capo-batch-mean+ref --seeds "${seeds10[@]}" --seeds-per-process 5 "$@"
python scripts/benchmark.py --envs Humanoid-v4 --algos capo-adv-only+ref capo-clip-only+ref --seeds "${seeds10[@]}" --seeds-per-process 5 "$@"
# the continuous reference check's own runs (RESULTS.md, "Reference PPO for continuous actions"): made by an earlier
# ppo_continuous.py, before the code hash, and stale since; the same command as then, at 1M steps in a store of its own
python scripts/benchmark.py --envs BipedalWalker-v3 --algos ppo+ref --seeds 1 2 3 4 5 --total-timesteps 1000000 \
    --results-dir benchmark/cleanrl_continuous --run-dir runs/cleanrl-check --seeds-per-process 5 --rerun-stale "$@"
python scripts/report.py
# omega against Monte Carlo truth, classic control and locomotion at reduced counts, with M = 32 continuations of each
# sample (issue 34: bias and variance apart; M matches the MuJoCo rollouts, so E[estimate | s, a]'s noise is about A*'s).
# Measured before it runs (benchmark/omega_cost_estimate.md, at M = 8): 3.15 core-hours without continuations, 0.49 per
# 8 continuations, so about 5.1 at M = 32. omega_mc.py runs on one core: two processes of about equal cost share the
# environments (each resumes from the points in benchmark/omega/ like a single one; each point's random seed follows
# the environment's name, not its place in --envs), then one report of all five from their stored samples, the same as
# one process of all five would write. Stopping the script stops both. Commit benchmark/omega/ as points come: at about
# 2.6 h on two cores the study outlasts a session, and a new machine resumes from the committed points (a seed whose
# points are all stored is not trained again; one with points left is, bit for bit, in ~2-16 core-minutes).
# Issue 43 (does a sample's own omega help its own advantage?) keeps each continuation's own (omega, A_s, A_l): the same
# two commands add them to the five environments' stored points (their training, batch and continuations again,
# checked bit for bit against each point, the Monte Carlo reused: about 2.6 core-hours at M = 32), and study
# InvertedPendulum-v4 and Humanoid-v4 (where CAPO beats PPO; capo+ref at 1M steps, Humanoid-v4 from 50% on), whose
# cost --estimate projects first (its seed 1 trained and kept for the study).
omega=(CartPole-v1 Acrobot-v1 MountainCarContinuous-v0 Hopper-v4 HalfCheetah-v4 InvertedPendulum-v4 Humanoid-v4)
m=32
parts=runs/omega/parts
mkdir -p "$parts"
python scripts/omega_mc.py --envs InvertedPendulum-v4 Humanoid-v4 --continuations $m --estimate 8 \
    > benchmark/omega_cost_estimate_wins.md  # the report reads it beside omega_cost_estimate.md
python scripts/omega_mc.py --envs Hopper-v4 MountainCarContinuous-v0 Humanoid-v4 --continuations $m --report "$parts/a.md" --figure "$parts/a.png" &
first=$!
trap 'kill "$first" 2>/dev/null || true' EXIT
trap 'exit 130' INT TERM
python scripts/omega_mc.py --envs CartPole-v1 Acrobot-v1 HalfCheetah-v4 InvertedPendulum-v4 --continuations $m --report "$parts/b.md" --figure "$parts/b.png"
wait "$first"
trap - EXIT INT TERM
python scripts/omega_mc.py --envs "${omega[@]}" --continuations $m --report-only
