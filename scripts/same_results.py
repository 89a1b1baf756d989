"""Do two versions of the five scripts train bit for bit alike? Seeded short runs (K = 1 and K = 3) of every script,
their final parameters and every logged scalar but SPS, compared exactly.

    git worktree add /tmp/old <commit>      # or any folder holding the other version's five scripts
    python scripts/same_results.py run /tmp/old /tmp/dumps-old
    python scripts/same_results.py run . /tmp/dumps-new
    python scripts/same_results.py compare /tmp/dumps-old /tmp/dumps-new
    CLEANRL_SEEDS=1 python scripts/same_results.py run . /tmp/dumps-new   # env i of seed s seeded s + i, as before issue 16
"""
import glob
import os
import subprocess
import sys

CONFIGS = {
    "discrete": ["--env-id", "CartPole-v1", "--num-envs", "2", "--num-steps", "64", "--total-timesteps", "1024", "--norm-obs", "--norm-reward"],
    "discrete_ref": ["--env-id", "CartPole-v1", "--num-envs", "2", "--num-steps", "64", "--total-timesteps", "1024", "--clip-vloss",
                     "--vf-coef", "0.25", "--norm-adv-scope", "minibatch", "--truncation", "terminal"],
    "continuous": ["--env-id", "Pendulum-v1", "--num-envs", "2", "--num-steps", "128", "--total-timesteps", "1024", "--norm-obs", "--norm-reward"],
    "a2c_d": ["--env-id", "CartPole-v1", "--num-envs", "4", "--total-timesteps", "1000", "--norm-obs"],
    "a2c_c": ["--env-id", "Pendulum-v1", "--num-envs", "4", "--total-timesteps", "1000"],
}
PLAN = [("capo_discrete.py", "discrete", []), ("capo_discrete.py", "discrete", ["--omega-source", "shuffled"]), ("capo_discrete.py", "discrete_ref", []),
        ("ppo_discrete.py", "discrete", []), ("ppo_discrete.py", "discrete_ref", []), ("capo_continuous.py", "continuous", []),
        ("ppo_continuous.py", "continuous", []), ("a2c.py", "a2c_d", []), ("a2c.py", "a2c_c", [])]


def run_one(script: str, flags: list[str], out: str) -> None:
    """Train in this process; save the agents' parameters and the scalars of every seed's run."""
    import torch
    import tyro
    from evaluate import load_script
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    m = load_script(os.path.abspath(script))
    if os.environ.get("CLEANRL_SEEDS"):
        m.env_seeds = lambda seed, num_envs, step=0: [seed + step + i for i in range(num_envs)]
    agents = m.main(tyro.cli(m.Args, args=flags + ["--run-dir", out + ".runs", "--run-name", "r__{seed}"]))
    scalars = {}
    for folder in sorted(glob.glob(out + ".runs/*")):
        acc = EventAccumulator(folder, size_guidance={"scalars": 0})
        acc.Reload()
        scalars[os.path.basename(folder)] = {t: [(e.step, e.value) for e in acc.Scalars(t)] for t in acc.Tags()["scalars"] if t != "charts/SPS"}
    torch.save({"params": [a.state_dict() for a in agents], "scalars": scalars}, out)


def main() -> None:
    if len(sys.argv) == 4 and sys.argv[1] == "run":
        src, dst = os.path.abspath(sys.argv[2]), sys.argv[3]
        os.makedirs(dst, exist_ok=True)
        for script, config, extra in PLAN:
            for K in (1, 3):
                out = os.path.abspath(f"{dst}/{script[:-3]}_{config}{'_' + extra[-1] if extra else ''}_K{K}.pt")
                subprocess.run(["rm", "-rf", out + ".runs"], check=True)
                flags = CONFIGS[config] + extra + ["--num-seeds", str(K), "--seed", "1"]
                done = subprocess.run([sys.executable, __file__, "one", os.path.join(src, script), out, *flags], cwd=src, capture_output=True, text=True)
                print(os.path.basename(out), "ok" if done.returncode == 0 else "FAILED: " + done.stderr[-500:], flush=True)
    elif len(sys.argv) >= 4 and sys.argv[1] == "one":
        run_one(sys.argv[2], sys.argv[4:], sys.argv[3])
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        import torch

        differ = 0
        for a in sorted(glob.glob(os.path.join(sys.argv[2], "*.pt"))):
            b = os.path.join(sys.argv[3], os.path.basename(a))
            x, y = torch.load(a, weights_only=False), torch.load(b, weights_only=False)
            params = len(x["params"]) == len(y["params"]) and all(
                p.keys() == q.keys() and all(torch.equal(p[k], q[k]) for k in p) for p, q in zip(x["params"], y["params"]))
            count = sum(len(v) for run in x["scalars"].values() for v in run.values())
            same = params and x["scalars"] == y["scalars"]
            print(f"{os.path.basename(a)}: parameters {'same' if params else 'DIFFER'}, scalars {'same' if x['scalars'] == y['scalars'] else 'DIFFER'} ({count} values)")
            differ += not same
        print("all the same" if not differ else f"{differ} differ")
        sys.exit(1 if differ else 0)
    else:
        sys.exit("usage: same_results.py run SCRIPTS_DIR OUT_DIR | compare OUT_DIR_A OUT_DIR_B")


if __name__ == "__main__":
    main()
