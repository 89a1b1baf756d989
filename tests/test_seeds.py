"""--num-seeds K: K full, independent runs in one process. Each seed starts as its single run would, keeps its own
statistics, normalisation, clipping and optimizer, and gets its own folder and model; a K-seed update on fixed data
equals K single-seed updates. One seed's failure stops only that seed, and no two seeds share an environment seed."""

import dataclasses
import json

import numpy as np
import pytest
import torch
from conftest import args_for, read_scalars, script

import machinery

ENV = {"discrete": "CartPole-v1", "continuous": "Pendulum-v1"}
SMALL = dict(num_envs=2, num_steps=32, total_timesteps=64, num_minibatches=2, update_epochs=2)


def make_args(name, tmp_path, **overrides):
    m = script(name)
    continuous = name.endswith("continuous") or overrides.pop("continuous", False)
    small = dict(SMALL) if name != "a2c" else dict(num_envs=2, num_steps=5, total_timesteps=10)
    args = m.Args(env_id=ENV["continuous" if continuous else "discrete"], run_dir=str(tmp_path), run_name="run{seed}")
    return m, dataclasses.replace(args, **{**small, **overrides})


def recording(m, monkeypatch):
    """Records each agent at creation, each batch collected and each permutation drawn."""
    rec = dict(initial=[], batches=[], perms=[])
    for cls_name in [n for n in ("Agent", "DiscreteAgent", "ContinuousAgent") if hasattr(m, n)]:
        base = getattr(m, cls_name)

        def init(self, *a, _base=base):
            _base.__init__(self, *a)
            rec["initial"].append({k: v.clone() for k, v in self.state_dict().items()})

        monkeypatch.setattr(m, cls_name, type(cls_name, (base,), {"__init__": init}))
    collect, randperm = m.collect, torch.randperm

    def recording_collect(self, agent):
        batch, episodes = collect(self, agent)
        rec["batches"].append({k: v.clone() for k, v in batch.items()})
        return batch, episodes

    def recording_randperm(*a, **k):  # the minibatch permutations (CAPO's shuffled omega has its own generator)
        perm = randperm(*a, **k)
        if "generator" not in k:
            rec["perms"].append(perm)
        return perm

    monkeypatch.setattr(m, "collect", recording_collect)
    monkeypatch.setattr(torch, "randperm", recording_randperm)
    return rec


def replaying(m, monkeypatch, batches, perms):
    """Every collect returns the next given batch (the envs still step, but their data is not used) and every
    permutation is the next given one."""
    batches, perms, collect, randperm = iter(batches), iter(perms), m.collect, torch.randperm
    monkeypatch.setattr(m, "collect", lambda self, agent: (next(batches), collect(self, agent)[1][:0]))
    monkeypatch.setattr(torch, "randperm", lambda *a, **k: randperm(*a, **k) if "generator" in k else next(perms))


CASES = [  # chosen so that gradient clipping, advantage normalisation and CAPO's eps_t all act
    ("ppo_discrete", dict(max_grad_norm=0.05)),
    ("capo_discrete", dict(norm_adv_scope="minibatch", clip_vloss=True, omega_source="shuffled")),
    ("ppo_continuous", dict(adv_clip=1.0)),
    ("capo_continuous", dict(max_grad_norm=0.05)),
    ("a2c", dict(max_grad_norm=0.05)),
    ("a2c", dict(continuous=True, norm_adv=True)),
]


@pytest.mark.parametrize("name,overrides", CASES)
def test_k_seed_training_equals_k_single_seed_runs_on_the_same_data(name, overrides, tmp_path, monkeypatch):
    """Train 3 seeds together, then each seed alone on exactly the batches and permutations its slice saw: the final
    parameters agree to float tolerance (the batched arithmetic may round differently, nothing else may differ)."""
    K, n = 3, 2
    m, args = make_args(name, tmp_path / "together", num_seeds=K, seed=4, **overrides)
    with monkeypatch.context() as mp:
        rec = recording(m, mp)
        together = m.main(args)
    assert len(together) == K and len(rec["initial"]) == K
    assert len(rec["perms"]) == (0 if name == "a2c" else K * args.update_epochs * len(rec["batches"]))
    for k in range(K):
        columns = slice(k * n, (k + 1) * n)
        batches = [{key: v[:, columns] for key, v in b.items()} for b in rec["batches"]]
        perms = rec["perms"][k::K]  # seed k's permutation of each epoch
        with monkeypatch.context() as mp:
            replaying(m, mp, batches, perms)
            [alone] = m.main(dataclasses.replace(args, num_seeds=1, seed=4 + k, run_dir=str(tmp_path / f"alone{k}")))
        moved = False
        for (key, a), b, first in zip(
            alone.state_dict().items(), together[k].state_dict().values(), rec["initial"][k].values()
        ):
            torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-6, msg=f"seed {k}: {key}")
            moved |= not torch.equal(a, first)
        assert moved  # the comparison is of trained parameters


@pytest.mark.parametrize("backend", ["gymnasium", "envpool"])
@pytest.mark.parametrize("name", ["capo_discrete", "ppo_continuous", "a2c"])
def test_seed_s_starts_as_its_single_run(name, backend, tmp_path, monkeypatch):
    """Initial parameters and first observations of seed 5 + k in a 3-seed run are those of the single run with seed 5 + k."""
    if backend == "envpool":
        pytest.importorskip("envpool")
    m, args = make_args(
        name, tmp_path, seed=5, env_backend=backend, **({"env_id": "Pendulum-v1"} if backend == "envpool" else {})
    )
    if backend == "envpool" and name != "ppo_continuous":
        args = dataclasses.replace(args, env_id="CartPole-v1")
    with monkeypatch.context() as mp:
        rec = recording(m, mp)
        m.main(dataclasses.replace(args, num_seeds=3, total_timesteps=args.num_envs * args.num_steps))
    together = rec
    for k in range(3):
        with monkeypatch.context() as mp:
            rec = recording(m, mp)
            m.main(
                dataclasses.replace(
                    args, seed=5 + k, total_timesteps=args.num_envs * args.num_steps, run_dir=str(tmp_path / str(k))
                )
            )
        for key, v in rec["initial"][0].items():
            assert torch.equal(together["initial"][k][key], v), (k, key)
        first, alone = together["batches"][0]["obs"][0], rec["batches"][0]["obs"][0]
        assert torch.equal(first[k * args.num_envs : (k + 1) * args.num_envs], alone), k
    assert not torch.equal(together["initial"][0]["critic.0.weight"], together["initial"][1]["critic.0.weight"])


@pytest.mark.parametrize("name,norm", [("ppo_discrete", False), ("capo_continuous", True), ("a2c", False)])
def test_one_seeds_huge_rewards_leave_the_others_untouched(name, norm, tmp_path, monkeypatch):
    """Seed 0's env columns get rewards x 1e4 (and, with normalisation on, observations x 100): seed 1's logged
    scalars and parameters are those of the run without it, so no statistic, normalisation or clip is shared."""
    m, args = make_args(
        name, tmp_path, num_seeds=2, total_timesteps=(128 if name != "a2c" else 40), norm_obs=norm, norm_reward=norm
    )
    make_envs = m.make_envs

    def scaled_make_envs(*a, **k):
        envs = make_envs(*a, **k)
        step, n = envs.step, envs.num_envs // 2

        def scaled_step(actions):
            obs, reward, term, trunc, infos = step(actions)
            reward, obs = reward.copy(), obs.copy()
            reward[:n] *= 1e4
            if norm:
                obs[:n] *= 100
            return obs, reward, term, trunc, infos

        envs.step = scaled_step
        return envs

    runs = {}
    for label in ("plain", "scaled"):
        with monkeypatch.context() as mp:
            if label == "scaled":
                mp.setattr(m, "make_envs", scaled_make_envs)
            runs[label] = m.main(dataclasses.replace(args, run_dir=str(tmp_path / label)))
    for a, b in zip(runs["plain"][1].parameters(), runs["scaled"][1].parameters()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)
    assert any(not torch.allclose(a, b) for a, b in zip(runs["plain"][0].parameters(), runs["scaled"][0].parameters()))
    plain, scaled = (read_scalars(tmp_path / label / "run2") for label in ("plain", "scaled"))
    for tag in ("losses/value_loss", "losses/grad_norm", "losses/policy_loss"):
        assert [v for _, v in plain[tag]] == pytest.approx([v for _, v in scaled[tag]], rel=1e-4), tag
    if norm:  # seed 0's own statistics absorb the scale; its parameters moved differently (checked above)
        return
    hit = read_scalars(tmp_path / "scaled" / "run1")["losses/grad_norm"]
    assert max(v for _, v in hit) > 10 * max(v for _, v in scaled["losses/grad_norm"])  # seed 0 was clipped hard, alone


@pytest.mark.parametrize("name", ["capo_discrete", "ppo_continuous", "a2c"])
def test_one_folder_and_one_model_per_seed(name, tmp_path):
    m, args = make_args(name, tmp_path, num_seeds=3, seed=7, save_model=True)
    agents = m.main(args)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run7", "run8", "run9"]
    for k, seed in enumerate((7, 8, 9)):
        saved = torch.load(tmp_path / f"run{seed}" / f"{name}.pt", weights_only=True)
        assert saved["args"]["seed"] == seed and saved["script"] == f"{name}.py"
        for key, v in agents[k].state_dict().items():
            assert torch.equal(saved["model"][key], v), (seed, key)
        steps = [s for s, _ in read_scalars(tmp_path / f"run{seed}")["charts/learning_rate"]]
        assert (
            steps == [args.num_envs * args.num_steps * (i + 1) for i in range(len(steps))]
            and steps[-1] == args.total_timesteps
        )
    if name.endswith("continuous"):  # each seed's own observation statistics
        means = [
            torch.load(tmp_path / f"run{s}" / f"{name}.pt", weights_only=True)["obs_rms"]["mean"] for s in (7, 8, 9)
        ]
        assert means[0].shape == (3,) and not torch.equal(means[0], means[1])


def test_default_run_names_carry_each_seed(tmp_path):
    m, args = make_args("ppo_discrete", tmp_path, num_seeds=2, seed=3, run_name=None)
    m.main(args)
    assert sorted(p.name.split("__")[2] for p in tmp_path.iterdir()) == ["3", "4"]


def test_clip_grad_norm_is_torchs_for_each_seed():
    m = script("ppo_discrete")
    torch.manual_seed(0)
    agents = [m.Agent(4, 2) for _ in range(3)]
    seeds = m.Seeds(agents)
    for p in seeds.parameters():
        p.grad = torch.randn_like(p) * torch.tensor([0.001, 1.0, 100.0]).view((3,) + (1,) * (p.dim() - 1))
    expected = []
    for k, agent in enumerate(agents):
        for p, stacked in zip(agent.parameters(), seeds.parameters()):
            p.grad = stacked.grad[k].clone()
        expected.append(torch.nn.utils.clip_grad_norm_(agent.parameters(), 0.5))
    norms = seeds.clip_grad_norm_(0.5)
    torch.testing.assert_close(norms, torch.stack(expected))
    assert norms[0] < 0.5 < norms[1]  # one seed unclipped, two clipped
    for k, agent in enumerate(agents):
        for p, stacked in zip(agent.parameters(), seeds.parameters()):
            torch.testing.assert_close(stacked.grad[k], p.grad)


@pytest.mark.parametrize("name", ["capo_discrete", "ppo_continuous", "a2c"])
def test_one_seeds_failure_stops_only_that_seed(name, tmp_path, monkeypatch, capsys):
    """Seed 1 of 3 gets NaN rewards from the second rollout on: it stops there (failed.json), the other two finish,
    save their models and end with the parameters of the same 3-seed run without the fault; the exit code is 3."""
    env = "Pendulum-v1" if name.endswith("continuous") else "CartPole-v1"
    m, args = args_for(name, tmp_path / "clean", num_seeds=3, env_id=env, save_model=True)
    clean = m.main(args)
    collect, calls = m.collect, []

    def poisoned(self, agent):
        batch, episodes = collect(self, agent)
        calls.append(1)
        if len(calls) >= 2:
            rewards = batch["rewards"].clone()
            rewards[:, args.num_envs : 2 * args.num_envs] = float("nan")
            batch = dict(batch, rewards=rewards)
        return batch, episodes

    monkeypatch.setattr(m, "collect", poisoned)
    with pytest.raises(SystemExit) as stop:
        m.main(dataclasses.replace(args, run_dir=str(tmp_path / "faulty")))
    assert stop.value.code == 3
    err = capsys.readouterr().err
    assert "seed 2 (run2): the loss became non-finite at iteration 2" in err and "seed(s) 2 failed" in err
    failed = json.loads((tmp_path / "faulty" / "run2" / "failed.json").read_text())
    assert failed == {
        "seed": 2,
        "iteration": 2,
        "global_step": 2 * args.num_envs * args.num_steps,
        "reason": "the loss became non-finite",
    }
    assert not (tmp_path / "faulty" / "run2" / f"{args.exp_name}.pt").exists()
    for k, seed in ((0, 1), (2, 3)):
        saved = torch.load(tmp_path / "faulty" / f"run{seed}" / f"{args.exp_name}.pt", weights_only=False)["model"]
        for key, p in clean[k].state_dict().items():
            assert torch.equal(saved[key], p), (seed, key)
    steps = [s for s, _ in read_scalars(tmp_path / "faulty" / "run2")["charts/learning_rate"]]
    assert steps == [args.num_envs * args.num_steps]  # it logged its first iteration only


def test_a_frozen_seed_keeps_the_parameters_it_had_before_its_failing_iteration(tmp_path, monkeypatch):
    m, args = args_for("ppo_discrete", tmp_path / "a", num_seeds=2, checkpoint_every=64, total_timesteps=192)
    collect, calls = m.collect, []

    def poisoned(self, agent):
        batch, episodes = collect(self, agent)
        calls.append(1)
        if len(calls) >= 2:
            rewards = batch["rewards"].clone()
            rewards[:, : args.num_envs] = float("nan")
            batch = dict(batch, rewards=rewards)
        return batch, episodes

    first = {}
    write = m.Experiment.write_checkpoint

    def keep_first(self, iteration, global_step):
        write(self, iteration, global_step)
        first.setdefault(iteration, torch.load(self.checkpoint, weights_only=True))

    monkeypatch.setattr(m, "collect", poisoned)
    monkeypatch.setattr(m.Experiment, "write_checkpoint", keep_first)
    with pytest.raises(SystemExit):
        m.main(args)
    last = torch.load(tmp_path / "a" / "run1" / "checkpoint.pt", weights_only=True)
    assert last["failed"] == {
        0: {"seed": 1, "iteration": 2, "global_step": 128, "reason": "the loss became non-finite"}
    }
    for key, p in last["params"].items():
        assert torch.equal(p[0], first[1]["params"][key][0]), key  # seed 1 as after iteration 1
        assert not torch.equal(p[1], first[1]["params"][key][1]) or "logstd" in key  # seed 2 trained on


def test_no_two_seeds_share_an_environment_seed():
    """Seeds 1-20 with 16 envs, at the start and at resumes: every environment seed distinct (CleanRL's seed + i
    shares 15 of 16); envpool's base + i ranges of different seeds do not overlap either."""
    assert machinery.env_seeds(1, 4)[1:] != machinery.env_seeds(2, 4)[:3]
    starts = [e for s in range(1, 21) for e in machinery.env_seeds(s, 16)]
    resumed = [e for s in range(1, 21) for step in (2048, 4096) for e in machinery.env_seeds(s, 16, step)]
    assert len(set(starts + resumed)) == len(starts + resumed) == 20 * 16 * 3
    bases = sorted(machinery.env_seeds(s, 16)[0] for s in range(1, 21))
    assert all(b - a >= 16 for a, b in zip(bases, bases[1:])) and max(bases) + 16 < 2**31
    assert machinery.env_seeds(3, 5) == machinery.env_seeds(3, 5)  # a function of (seed, step) only


@pytest.mark.parametrize("name", ["ppo_discrete", "capo_continuous"])  # Rollout and env_seeds are machinery.py's
def test_a_seeds_first_observations_follow_its_environment_seeds(name):
    """The rollout resets env i of seed s with env_seeds(s, n)[i]: CartPole's first observation is the one gymnasium
    gives for that seed."""
    import gymnasium as gym

    m = script(name)
    envs = (
        m.make_envs("CartPole-v1", 3, seeds=[4, 5])
        if name.startswith(("ppo_discrete", "capo_discrete", "a2c"))
        else None
    )
    if envs is None:
        pytest.skip("a continuous-action script")
    rollout = m.Rollout(envs, seeds=[4, 5], num_steps=4, gamma=0.99, norm_obs=False, norm_reward=False)
    expected = [gym.make("CartPole-v1").reset(seed=e)[0] for s in (4, 5) for e in machinery.env_seeds(s, 3)]
    assert np.array_equal(rollout.next_obs, np.stack(expected))


def capo_path(m, mp, K):
    """Records every step of CAPO's update as (K, ...) per seed: omega, A_s, A_l and the fused A (Eq. 10-14), eps_t
    (Eq. 17), each minibatch's traced loss and what it logs (Eq. 19-21), each gradient norm before clipping, and
    Adam's state at the end."""
    rec = dict(path=[], losses=[], norms=[], adam=[])

    def by_seed(x):  # (num_steps, K num_envs) -> (K, num_steps, num_envs); a (K,) or scalar result -> (K, -1)
        return x.unflatten(1, (K, -1)).transpose(0, 1) if x.dim() == 2 and x.shape[0] > K else x.reshape(K, -1)

    fuse, clip_range, per_seed, clip_norm = m.fuse_advantages, m.clip_range, m.Seeds.per_seed, m.Seeds.clip_grad_norm_

    def recording_fuse(adv_s, adv_l, omega):
        fused = fuse(adv_s, adv_l, omega)
        rec["path"].append(dict(A_s=by_seed(adv_s), A_l=by_seed(adv_l), omega=by_seed(omega), A=by_seed(fused)))
        return fused

    def recording_clip_range(omega, eps_min, eps_max):
        eps = clip_range(omega, eps_min, eps_max)
        rec["path"][-1]["eps"] = by_seed(eps)
        return eps

    def recording_per_seed(self, fn):
        batched = per_seed(self, fn)

        def call(*xs):
            out = batched(*xs)
            if isinstance(out, tuple):  # the minibatch loss: (loss, logged)
                rec["losses"].append(torch.cat([by_seed(o.detach()) for o in out], 1))
            return out

        return call

    def recording_clip_norm(self, max_norm):
        norms = clip_norm(self, max_norm)
        rec["norms"].append(norms.detach().clone().reshape(K))
        return norms

    adam = torch.optim.Adam

    class RecordingAdam(adam):
        def __init__(self, params, **k):
            super().__init__(params, **k)
            rec["adam"].append(self)

    mp.setattr(m, "fuse_advantages", recording_fuse)
    mp.setattr(m, "clip_range", recording_clip_range)
    mp.setattr(m.Seeds, "per_seed", recording_per_seed)
    mp.setattr(m.Seeds, "clip_grad_norm_", recording_clip_norm)
    mp.setattr(torch.optim, "Adam", RecordingAdam)
    return rec


REF = dict(
    truncation="terminal", clip_vloss=True, vf_coef=0.25, norm_adv_scope="minibatch", ent_coef=0.0, norm_stats="env"
)
PACKING_CASES = {  # the paper's settings, the [env.ref] settings of the Humanoid-v4 cell, and its batch-mean control
    "paper": dict(max_grad_norm=0.05),
    "ref": REF,
    "batch-mean+ref": dict(REF, omega_source="batch-mean"),
    "shuffled": dict(omega_source="shuffled"),
}
MECHANISM = ("capo/omega_mean", "capo/omega_std", "capo/eps_mean")
LOSSES = ("losses/policy_loss", "losses/value_loss", "losses/entropy", "losses/clipfrac", "losses/grad_norm")


@pytest.mark.parametrize("K", [1, 2, 5])
@pytest.mark.parametrize("settings", list(PACKING_CASES))
def test_a_k_seed_capo_update_is_each_seeds_single_seed_update(K, settings, tmp_path, monkeypatch):
    """Seeds 4..4+K-1 trained together, then each alone on the batches and permutations its slice saw. The first
    rollout's values and log-probabilities are each seed's own agent's; omega (after the ablation, per seed), both
    GAEs, the fused A and eps_t are the same numbers bit for bit (column-wise math over the same data), and what each
    seed logs of them agrees to float rounding (with the batch-mean ablation, a mean over a seed's columns of the
    packed batch may round differently, so there they agree to float rounding too); each minibatch's loss and logged
    terms, each gradient norm, Adam's moments and the final parameters agree to float tolerance (vmap and the traced
    graph may round differently; nothing else may differ). K = 1 checks the replay itself."""
    n = 2
    m, args = make_args("capo_continuous", tmp_path / "together", num_seeds=K, seed=4, **PACKING_CASES[settings])
    args = dataclasses.replace(args, total_timesteps=3 * args.num_envs * args.num_steps)
    with monkeypatch.context() as mp:
        rec = recording(m, mp)
        together = capo_path(m, mp, K)
        agents = m.main(args)
    iterations, steps = len(rec["batches"]), len(together["norms"])
    assert iterations == 3 and steps == 3 * args.update_epochs * args.num_minibatches == len(together["losses"])
    first = rec["batches"][0]
    for k, initial in enumerate(rec["initial"]):  # the rollout acted with each seed's own agent
        agent = m.Agent(3, 1)
        agent.load_state_dict(initial)
        obs, actions = first["obs"][:, k * n : (k + 1) * n], first["actions"][:, k * n : (k + 1) * n]
        with torch.no_grad():
            logprob, value = agent.log_prob(actions, agent.actor_mean(obs)), agent.get_value(obs)
        torch.testing.assert_close(first["values"][:, k * n : (k + 1) * n], value, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(first["logprobs"][:, k * n : (k + 1) * n], logprob, rtol=1e-5, atol=1e-5)
    for k in range(K):
        columns = slice(k * n, (k + 1) * n)
        batches = [{key: v[:, columns] for key, v in b.items()} for b in rec["batches"]]
        with monkeypatch.context() as mp:
            replaying(m, mp, batches, rec["perms"][k::K])
            alone = capo_path(m, mp, 1)
            [agent] = m.main(dataclasses.replace(args, num_seeds=1, seed=4 + k, run_dir=str(tmp_path / f"alone{k}")))
        assert len(alone["path"]) == len(together["path"]) == iterations and len(alone["losses"]) == steps
        for i, (mine, its) in enumerate(zip(together["path"], alone["path"])):
            assert mine.keys() == its.keys() == {"A_s", "A_l", "omega", "A", "eps"}
            for key in mine:
                if settings.startswith("batch-mean"):  # the mean of a strided column block may round differently
                    torch.testing.assert_close(mine[key][k], its[key][0], rtol=1e-6, atol=1e-7)
                else:
                    assert torch.equal(mine[key][k], its[key][0]), f"seed {k}, iteration {i}: {key}"
        omega = together["path"][0]["omega"][k]
        assert 0 <= omega.min() <= omega.max() <= 1 and (settings.startswith("batch-mean") or omega.min() < omega.max())
        for step, (mine, its) in enumerate(zip(together["losses"], alone["losses"])):
            torch.testing.assert_close(mine[k], its[0], rtol=1e-4, atol=1e-6, msg=f"seed {k}, loss of step {step}")
        logged, own = (
            read_scalars(tmp_path / "together" / f"run{4 + k}"),
            read_scalars(tmp_path / f"alone{k}" / f"run{4 + k}"),
        )
        for tag in MECHANISM + LOSSES:  # each seed logs its own (a mean over a strided view may round differently)
            assert [s for s, _ in logged[tag]] == [s for s, _ in own[tag]] and len(own[tag]) == iterations, (k, tag)
        for tag in MECHANISM:
            assert [v for _, v in logged[tag]] == pytest.approx([v for _, v in own[tag]], rel=1e-6, abs=1e-6), (k, tag)
        for tag in LOSSES:
            assert [v for _, v in logged[tag]] == pytest.approx([v for _, v in own[tag]], rel=1e-4, abs=1e-6), (k, tag)
        torch.testing.assert_close(
            torch.stack([x[k] for x in together["norms"]]), torch.cat(alone["norms"]), rtol=1e-4, atol=1e-7
        )
        [opt_k], [opt_1] = together["adam"], alone["adam"]
        for p_k, p_1 in zip(opt_k.param_groups[0]["params"], opt_1.param_groups[0]["params"]):
            mine, its = opt_k.state[p_k], opt_1.state[p_1]
            assert int(mine["step"]) == int(its["step"]) == steps
            for moment in ("exp_avg", "exp_avg_sq"):
                m_k = mine[moment][k] if K > 1 else mine[moment]
                scale = its[moment].abs().max().item()  # relative to the tensor: entries near 0 carry rounding only
                torch.testing.assert_close(m_k, its[moment], rtol=1e-3, atol=1e-4 * scale, msg=f"seed {k}: {moment}")
        for (key, a), b in zip(agent.state_dict().items(), agents[k].state_dict().values()):
            torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-6, msg=f"seed {k}: {key}")
    if settings == "paper":  # the clip acts at every step (max_grad_norm 0.05)
        assert (torch.stack(together["norms"]) > args.max_grad_norm).all()
    if settings == "batch-mean+ref":  # one omega per seed and iteration: its own batch's mean
        omega = together["path"][0]["omega"]
        assert all(torch.unique(omega[k]).numel() == 1 for k in range(K))
        assert K == 1 or torch.unique(omega[:, 0, 0]).numel() > 1  # the seeds' means differ: one over all would show


def test_bootstrap_values_of_a_few_envs_use_each_rows_own_seed():
    """A time limit bootstraps from V(final obs) of the envs it cut, with their seeds' critics (Seeds.get_value with
    `seed`): rows from seeds 3, 0, 4, 4, 1 of a 5-seed Seeds get each seed's own value."""
    m = script("capo_continuous")
    agents = [machinery.seeded(s, lambda: m.Agent(3, 1)) for s in range(5)]
    seeds, x = m.Seeds(agents), torch.randn(5, 3)
    rows = np.array([3, 0, 4, 4, 1])
    with torch.no_grad():
        got = seeds.get_value(x, rows)
        want = torch.stack([agents[k].get_value(x[i : i + 1])[0] for i, k in enumerate(rows)])
    torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-7)
    assert not torch.allclose(got[2], agents[0].get_value(x[2:3])[0].detach())  # the seeds' critics do differ


def test_each_seeds_action_noise_is_its_own_standard_normal_stream(tmp_path, monkeypatch):
    """In a 5-seed process the actions are drawn from one shared random stream: each seed's noise z = (a - mean) / std
    is still standard normal, uncorrelated with every other seed's and with its own previous step. (vmap's
    randomness 'same' would give correlation 1 between seeds; a draw frozen into the traced graph, 1 between steps.)"""
    K = 5
    m, args = make_args(
        "capo_continuous",
        tmp_path,
        num_seeds=K,
        env_id="BipedalWalker-v3",
        num_envs=1,
        num_steps=512,
        total_timesteps=512,
        num_minibatches=4,
        update_epochs=1,
    )
    with monkeypatch.context() as mp:
        rec = recording(m, mp)
        m.main(args)
    [batch] = rec["batches"]
    z = []
    for k, initial in enumerate(rec["initial"]):
        agent = m.Agent(24, 4)
        agent.load_state_dict(initial)
        with torch.no_grad():  # the first rollout acts with the initial parameters, log-std 0
            z.append((batch["actions"][:, k] - agent.actor_mean(batch["obs"][:, k])).flatten())
    z = torch.stack(z)  # (K, 512 steps x 4 action dimensions)
    bound = 4 / z.shape[1] ** 0.5  # 4 standard errors of a mean or a correlation
    assert z.mean(1).abs().max() < bound and (z.var(1) - 1).abs().max() < 0.15
    r = torch.corrcoef(z)
    assert (r - torch.eye(K)).abs().max() < bound
    steps = z.view(K, 512, 4)
    lag1 = [torch.corrcoef(torch.stack([s[:-1].flatten(), s[1:].flatten()]))[0, 1] for s in steps]
    assert max(abs(x) for x in lag1) < bound
