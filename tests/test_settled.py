"""Issue 16: the scripts read in order, recording has a fallback, one seed's failure is its own, W&B tracking,
the learning rate across a resume with a new budget, envpool's resume seeds, CleanRL's per-env normalisation."""

import ast
import dataclasses
import glob
import json
import re
import struct
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import SCRIPTS, read_scalars, script

import machinery

ROOT = Path(__file__).resolve().parent.parent
SMALL = dict(env_id="CartPole-v1", num_envs=2, num_steps=32, total_timesteps=256, num_minibatches=2, update_epochs=2)


def args_for(name, tmp_path, **overrides):
    m = script(name)
    small = dict(SMALL) if name != "a2c" else dict(env_id="CartPole-v1", num_envs=2, num_steps=5, total_timesteps=50)
    return m, m.Args(run_dir=str(tmp_path), run_name="run{seed}", **{**small, **overrides})


@pytest.mark.parametrize("name", SCRIPTS)
def test_reading_order(name):
    """Args (the environment, the budget and the seed first), the Agent, the algorithm's functions, the rollout loop, a
    main of at most 150 lines as ruff formats it (110 before the format: the same statements, one argument a line where
    a call runs past 120 columns), then the script's own argument checks: at most 560 lines; the machinery is
    machinery.py's."""
    source = (ROOT / f"{name}.py").read_text()
    tree = ast.parse(source)
    top = {n.name: n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    assert top["main"].end_lineno - top["main"].lineno + 1 <= 150 and len(source.splitlines()) <= 560
    order = [n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))]
    assert (
        order.index("Args")
        < order.index("td_residuals")
        < order.index("collect")
        < order.index("main")
        < order.index("check_args")
    )
    assert not {"Seeds", "Experiment", "Rollout", "RunningMeanStd", "EnvpoolVecEnv"} & set(order)
    assert [n.target.id for n in top["Args"].body if isinstance(n, ast.AnnAssign)][:3] == [
        "env_id",
        "total_timesteps",
        "seed",
    ]
    names = [t.id for n in tree.body if isinstance(n, ast.Assign) for t in n.targets if isinstance(t, ast.Name)]
    assert len(names) == len(set(names)), "a module constant is defined twice"


@pytest.mark.parametrize("name", SCRIPTS)
def test_no_private_torch_api_no_blanket_warning_filter_no_experimental_import_at_the_top(name):
    source = (ROOT / f"{name}.py").read_text()
    assert not re.search(r"torch\._[a-z]", source)
    assert not re.search(r"simplefilter\(\"ignore\"\)", source)
    top_imports = [n for n in ast.parse(source).body if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert not any("experimental" in ast.unparse(n) for n in top_imports)


def test_pyproject_declares_the_torch_ci_installs():
    pinned = re.search(r"torch==([\d.]+)", (ROOT / ".ci" / "run").read_text()).group(1)
    spec = re.search(r'"torch([^"]*)"', (ROOT / "pyproject.toml").read_text()).group(1)
    from packaging.specifiers import SpecifierSet

    assert pinned in SpecifierSet(spec) and "2.1.0" not in SpecifierSet(spec)


@pytest.mark.parametrize("name", ["capo_discrete", "a2c"])
def test_eager_fallback_gives_the_parameters_of_the_recorded_run(name, tmp_path, monkeypatch, capsys):
    m, args = args_for(name, tmp_path / "traced", num_seeds=3)
    traced = m.main(args)
    assert "run eagerly" not in capsys.readouterr().out

    def no_trace(*a, **k):
        raise RuntimeError("tracing is unavailable")

    monkeypatch.setattr(torch.jit, "trace", no_trace)
    monkeypatch.setattr(machinery, "NOTED_EAGER", [])
    eager = m.main(dataclasses.replace(args, run_dir=str(tmp_path / "eager")))
    assert capsys.readouterr().out.count("run eagerly") == 1  # one note, however many functions fall back
    for a, b in zip(traced, eager):
        for (key, p), q in zip(a.state_dict().items(), b.state_dict().values()):
            torch.testing.assert_close(q, p, rtol=0, atol=1e-6, msg=key)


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


def wandb_records(path):
    """The records of an offline W&B run file (LevelDB-log framing of protobuf records)."""
    from wandb.proto import wandb_internal_pb2 as pb

    data, pos, buf = Path(path).read_bytes(), 7, b""
    assert data[:4] == b":W&B"
    while pos + 7 <= len(data):
        left = 32768 - pos % 32768
        if left < 7:
            pos += left
            continue
        _, length, kind = struct.unpack("<IHB", data[pos : pos + 7])
        if length == 0 and kind == 0:
            pos += left
            continue
        buf, pos = buf + data[pos + 7 : pos + 7 + length], pos + 7 + length
        if kind in (1, 4):  # a full record, or the last piece of one
            record = pb.Record()
            record.ParseFromString(buf)
            yield record
            buf = b""


def test_track_logs_each_seed_to_its_own_offline_wandb_run(tmp_path, monkeypatch):
    wandb = pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_DIR", str(tmp_path))
    monkeypatch.setenv("WANDB_SILENT", "true")
    m, args = args_for("capo_discrete", tmp_path / "runs", num_seeds=2, track=True)
    m.main(args)
    # run.finish() can return before W&B's service has written the run's file (one in ~4 runs, a 7-byte file here);
    # a real process flushes at exit, and teardown is that exit's flush
    wandb.teardown()
    runs = {}
    for f in glob.glob(str(tmp_path / "wandb" / "offline-run-*" / "run-*.wandb")):
        name, rows = None, []
        for r in wandb_records(f):
            kind = r.WhichOneof("record_type")
            if kind == "run":
                name = r.run.display_name
            elif kind == "history":
                rows.append({i.key or "/".join(i.nested_key): json.loads(i.value_json) for i in r.history.item})
        runs[name] = rows
    assert sorted(runs) == ["run1", "run2"]
    for name, rows in runs.items():
        tb = read_scalars(tmp_path / "runs" / name)
        for tag in ("losses/value_loss", "capo/omega_mean", "charts/episodic_return"):
            logged = [(row["global_step"], row[tag]) for row in rows if tag in row]
            assert [s for s, _ in logged] == [s for s, _ in tb[tag]]
            assert np.allclose([v for _, v in logged], [v for _, v in tb[tag]], rtol=1e-6)


def test_track_without_wandb_names_the_extra(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "wandb", None)
    m, args = args_for("ppo_discrete", tmp_path, track=True)
    with pytest.raises(SystemExit, match=r'--track needs the wandb package: pip install -e "\.\[track\]"'):
        m.main(args)


@pytest.mark.parametrize("name", ["ppo_discrete", "a2c"])
def test_a_larger_budget_on_resume_anneals_on_from_the_last_rate(name, tmp_path):
    """1024 -> 2048 steps at 256 per iteration: 1, 0.75, 0.5, 0.25, then from 0.25 down to 0 over 4 more iterations,
    never up (restarting the schedule would give 0.5 at iteration 5)."""
    m = script(name)
    base = dict(
        env_id="CartPole-v1",
        num_envs=2,
        num_steps=128,
        run_dir=str(tmp_path),
        run_name="run",
        checkpoint_every=256,
        learning_rate=1.0 if name == "a2c" else 1.0,
        anneal_lr=True,
    )
    if name != "a2c":
        base.update(num_minibatches=2, update_epochs=1)
    m.main(m.Args(**base, total_timesteps=1024))
    m.main(m.Args(**base, total_timesteps=2048, resume=True))
    rates = [v for _, v in read_scalars(tmp_path / "run")["charts/learning_rate"]]
    assert rates == pytest.approx([1, 0.75, 0.5, 0.25, 0.25 * 4 / 5, 0.25 * 3 / 5, 0.25 * 2 / 5, 0.25 / 5])


def test_envpool_resume_starts_from_other_states_and_a_seed_gives_back_its_states():
    pytest.importorskip("envpool")
    envs = machinery.EnvpoolVecEnv("CartPole-v1", 2, [1, 2])
    first = envs.reset(seed=[e for s in (1, 2) for e in machinery.env_seeds(s, 2)])[0]
    resumed = envs.reset(seed=[e for s in (1, 2) for e in machinery.env_seeds(s, 2, 1024)])[0]
    again = envs.reset(seed=[e for s in (1, 2) for e in machinery.env_seeds(s, 2)])[0]
    assert not np.array_equal(first, resumed) and np.array_equal(first, again)
    envs.close()


def test_no_dual_gae_without_the_adaptive_advantage(tmp_path, monkeypatch):
    m, args = args_for("capo_discrete", tmp_path, adaptive_advantage=False)
    monkeypatch.setattr(m, "dual_gae", lambda *a: pytest.fail("dual_gae ran under --no-adaptive-advantage"))
    assert len(m.main(args)) == 1


@pytest.mark.parametrize("name", ["ppo_continuous", "capo_discrete"])
def test_norm_stats_env_keeps_one_set_per_env_that_sees_final_observations(name, tmp_path):
    """CountTerm: observations 0 (reset), 1, 2, and 3 at the termination, which resets to 0. Over 8 steps each env's
    statistics see the reset 0, the 8 next observations 1,2,0,1,2,0,1,2 and the two final 3s: 11 rows, mean 15/11;
    the shared statistics see 2 x 9 rows without the final observations, mean 9/9 (the 1e-4 prior count aside)."""
    m = script(name)
    kind = "Continuous" if name.endswith("continuous") else "Discrete"
    from conftest import StubAgent

    for stats, count, mean in (("env", 11, 15 / 11), ("run", 18, 9 / 9)):
        envs = (
            m.make_envs(f"CountTerm{kind}-v0", 2)
            if kind == "Discrete"
            else m.gym.vector.SyncVectorEnv(
                [machinery.make_env(f"CountTerm{kind}-v0") for _ in range(2)],
                autoreset_mode=m.gym.vector.AutoresetMode.SAME_STEP,
            )
        )
        rollout = m.Rollout(envs, 8, 0.99, True, False, 1, True, stats)
        m.collect(rollout, StubAgent(kind == "Continuous"))
        assert rollout.obs_rms.count == pytest.approx([1e-4 + count] * (2 if stats == "env" else 1))
        assert rollout.obs_rms.mean[:, 0] == pytest.approx([mean] * (2 if stats == "env" else 1), rel=1e-4)
        saved = rollout.saved_obs_stats(0)  # one set for the saved model: both envs' pooled
        assert saved["count"] == pytest.approx(2 * (1e-4 + count) if stats == "env" else 1e-4 + count)
        assert saved["mean"].item() == pytest.approx(mean, rel=1e-4)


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
    rollout = m.Rollout(envs, 4, 0.99, False, False, [4, 5])
    expected = [gym.make("CartPole-v1").reset(seed=e)[0] for s in (4, 5) for e in machinery.env_seeds(s, 3)]
    assert np.array_equal(rollout.next_obs, np.stack(expected))


def killed_after_checkpoint(m, monkeypatch, iteration):
    """The run stops (as if killed) right after the checkpoint of `iteration`."""
    original = m.Experiment.maybe_checkpoint

    def then_stop(self, it, step):
        original(self, it, step)
        if it == iteration:
            raise KeyboardInterrupt

    monkeypatch.setattr(m.Experiment, "maybe_checkpoint", then_stop)


def test_a_resume_undoes_a_failure_of_the_killed_attempt_after_its_checkpoint(tmp_path, monkeypatch):
    m, args = args_for("ppo_discrete", tmp_path, num_seeds=2, checkpoint_every=64, total_timesteps=192, save_model=True)
    with monkeypatch.context() as mp:
        killed_after_checkpoint(m, mp, 1)
        with pytest.raises(KeyboardInterrupt):
            m.main(args)
    # what the killed attempt left after it
    (tmp_path / "run2" / "failed.json").write_text('{"seed": 2, "iteration": 2}')
    m.main(dataclasses.replace(args, resume=True))
    assert not (tmp_path / "run2" / "failed.json").exists() and (tmp_path / "run2" / f"{args.exp_name}.pt").exists()


def test_a_resume_with_a_smaller_budget_finishes_and_saves(tmp_path, monkeypatch):
    m, args = args_for("capo_discrete", tmp_path, checkpoint_every=64, total_timesteps=256, save_model=True)
    with monkeypatch.context() as mp:
        killed_after_checkpoint(m, mp, 2)
        with pytest.raises(KeyboardInterrupt):
            m.main(args)
    assert not (tmp_path / "run1" / f"{args.exp_name}.pt").exists()
    m.main(dataclasses.replace(args, resume=True, total_timesteps=128))
    assert (tmp_path / "run1" / f"{args.exp_name}.pt").exists()
    assert torch.load(tmp_path / "run1" / "checkpoint.pt", weights_only=True)["iteration"] == 2


def test_envpool_reset_accepts_an_int_and_replays_the_same_seeds():
    pytest.importorskip("envpool")
    envs = machinery.EnvpoolVecEnv("CartPole-v1", 2, [1])
    seeds = machinery.env_seeds(1, 2)
    a, b = envs.reset(seed=seeds)[0], envs.reset(seed=seeds)[0]
    assert np.array_equal(a, b) and envs.reset(seed=0)[0].shape == (2, 4)
    envs.close()


def test_observations_of_more_than_one_dimension_are_refused_in_one_sentence():
    import gymnasium as gym

    class Image(gym.Env):
        observation_space, action_space = gym.spaces.Box(0, 1, (2, 3)), gym.spaces.Discrete(2)

    gym.register("ImageObs-v0", entry_point=Image)
    with pytest.raises(SystemExit, match=r"these scripts need flat Box ones \(one dimension\)"):
        script("capo_discrete").make_envs("ImageObs-v0", 1)
