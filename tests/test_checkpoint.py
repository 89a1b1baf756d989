"""--checkpoint-every and --resume: a killed run continues from its checkpoint with the same parameters, optimizer
state, statistics and random state, its TensorBoard curve continues without a repeated or missing step, and a
resume exactly at a rollout boundary (where the environments are reset anyway) trains bit for bit as if never stopped.
A resume with a new budget anneals the learning rate on from where it was, and finishes and saves."""

import copy
import dataclasses
import signal
import subprocess
import sys
import time
import types

import pytest
import torch
from conftest import args_for, read_scalars, script

import machinery

ENV = {"discrete": "CartPole-v1", "continuous": "Pendulum-v1"}


def tiny(name, continuous=False):
    small = (
        dict(num_envs=2, num_steps=5)
        if name == "a2c"
        else dict(num_envs=2, num_steps=16, num_minibatches=2, update_epochs=2)
    )
    return dict(small, env_id=ENV["continuous" if continuous or name.endswith("continuous") else "discrete"])


def flags(settings):
    return [f"--{k.replace('_', '-')}={v}" for k, v in settings.items()]


@pytest.mark.parametrize("name", ["ppo_discrete", "capo_continuous", "a2c"])
def test_sigkill_after_a_checkpoint_then_resume(name, tmp_path, monkeypatch):
    settings = dict(
        tiny(name),
        total_timesteps=200 * 32 if name != "a2c" else 400 * 10,
        checkpoint_every=32 if name != "a2c" else 10,
        run_dir=tmp_path,
        run_name="r",
    )
    proc = subprocess.Popen(
        [sys.executable, f"{name}.py", *flags(settings)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    checkpoint = tmp_path / "r" / "checkpoint.pt"
    deadline = time.time() + 120
    while not checkpoint.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.01)
    time.sleep(0.2)  # a few more iterations (and checkpoints) into the run
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read()
    m = script(name)
    saved = torch.load(checkpoint, weights_only=True)
    assert 0 < saved["global_step"] < settings["total_timesteps"]
    seen, optimizers = {}, []
    for opt_name in ("Adam", "RMSprop"):
        base = getattr(torch.optim, opt_name)
        monkeypatch.setattr(
            torch.optim,
            opt_name,
            type(
                opt_name,
                (base,),
                {"__init__": lambda self, *a, _b=base, **k: (_b.__init__(self, *a, **k), optimizers.append(self))[0]},
            ),
        )
    collect = m.collect

    def first_collect(self, agent):  # the state right after the resume, before anything trains
        if not seen:
            seen.update(
                params={k: v.detach().clone() for k, v in agent.params.items()},
                rollout=self.state_dict(),
                optimizer=copy.deepcopy(optimizers[0].state_dict()),
            )
        return collect(self, agent)

    monkeypatch.setattr(m, "collect", first_collect)
    args = dataclasses.replace(m.Args(), **{**settings, "run_dir": str(tmp_path), "resume": True})
    m.main(args)
    for key, value in saved["params"].items():
        assert torch.equal(seen["params"][key], value), key
    for key in ("obs_rms", "return_rms"):
        if saved["rollout"][key] is not None:
            assert (
                torch.equal(torch.as_tensor(seen["rollout"][key]["mean"]), saved["rollout"][key]["mean"])
                and seen["rollout"][key]["count"] == saved["rollout"][key]["count"]
            )
    assert torch.equal(seen["rollout"]["discounted_return"], saved["rollout"]["discounted_return"])
    for i, state in saved["optimizer"]["state"].items():
        for key, value in state.items():
            assert torch.equal(torch.as_tensor(seen["optimizer"]["state"][i][key]), torch.as_tensor(value)), (i, key)
    batch = settings["num_envs"] * settings["num_steps"]
    scalars = read_scalars(tmp_path / "r")
    for tag in ("charts/learning_rate", "losses/value_loss", "charts/SPS"):
        # each step once
        assert [s for s, _ in scalars[tag]] == list(range(batch, settings["total_timesteps"] + 1, batch)), tag
    assert torch.load(checkpoint, weights_only=True)["global_step"] == settings["total_timesteps"]


CASES = [
    ("ppo_discrete", 1, {}),
    ("capo_discrete", 1, dict(omega_source="shuffled", norm_obs=True, norm_reward=True)),
    ("capo_continuous", 2, {}),
    ("a2c", 1, dict(norm_obs=True)),
]


@pytest.mark.parametrize("name,num_seeds,extra", CASES)
def test_resume_at_a_rollout_boundary_is_bit_identical(name, num_seeds, extra, tmp_path, monkeypatch):
    """On CountEight every episode ends with the 8-step rollout, so the environments are reset at the boundary
    either way: stopped right after the checkpoint of iteration 3 and resumed, a run ends with the parameters and
    the logged scalars of the run that was never stopped."""
    m = script(name)
    kind = "Continuous" if name.endswith("continuous") else "Discrete"
    settings = dict(
        env_id=f"CountEight{kind}-v0",
        num_envs=2,
        num_steps=8,
        total_timesteps=6 * 16,
        num_seeds=num_seeds,
        run_name="r{seed}",
        **extra,
    )
    if name != "a2c":
        settings.update(num_minibatches=2, update_epochs=2)
    [uninterrupted] = [m.main(dataclasses.replace(m.Args(run_dir=str(tmp_path / "straight")), **settings))]
    save = machinery.save_checkpoint

    def save_then_die(path, state):
        save(path, state)
        raise KeyboardInterrupt  # killed right after the first checkpoint, at the end of iteration 3

    args = dataclasses.replace(m.Args(run_dir=str(tmp_path / "stopped")), **settings, checkpoint_every=3 * 16)
    with monkeypatch.context() as mp:
        mp.setattr(machinery, "save_checkpoint", save_then_die)
        with pytest.raises(KeyboardInterrupt):
            m.main(args)
    assert torch.load(tmp_path / "stopped" / "r1" / "checkpoint.pt", weights_only=True)["global_step"] == 3 * 16
    resumed = m.main(dataclasses.replace(args, resume=True))
    assert len(resumed) == num_seeds
    for a, b in zip(uninterrupted, resumed):
        for (key, x), y in zip(a.state_dict().items(), b.state_dict().values()):
            assert torch.equal(x, y), key
    for seed in range(1, num_seeds + 1):
        straight, stopped = (read_scalars(tmp_path / d / f"r{seed}") for d in ("straight", "stopped"))
        straight.pop("charts/SPS"), stopped.pop("charts/SPS")
        assert straight == stopped


def test_resume_refuses_what_it_cannot_continue(tmp_path):
    m = script("ppo_discrete")
    base = dataclasses.replace(
        m.Args(run_dir=str(tmp_path), run_name="r"), **tiny("ppo_discrete"), total_timesteps=64, checkpoint_every=32
    )

    def refusal(**changes):
        with pytest.raises(SystemExit) as err:
            m.main(dataclasses.replace(base, resume=True, **changes))
        return str(err.value.code)

    assert (
        refusal()
        == f"error: --resume: there is no checkpoint {tmp_path / 'r' / 'checkpoint.pt'} (a run writes one with --checkpoint-every)."
    )
    m.main(base)
    path = tmp_path / "r" / "checkpoint.pt"
    events = sorted(p.stat().st_mtime_ns for p in (tmp_path / "r").iterdir())
    result = subprocess.run(
        [
            sys.executable,
            "ppo_discrete.py",
            *flags(dict(tiny("ppo_discrete"), total_timesteps=64, checkpoint_every=32, run_dir=tmp_path, run_name="r")),
            "--resume",
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0 and result.stdout.strip() == "r: finished at step 64; nothing to resume."
    assert sorted(p.stat().st_mtime_ns for p in (tmp_path / "r").iterdir()) == events  # nothing written
    assert (
        refusal(learning_rate=1e-3)
        == "error: --resume: the checkpoint was made with --learning-rate 0.00025, not 0.001; only --total-timesteps may change."
    )
    assert refusal(total_timesteps=32) == "error: --resume: --total-timesteps 32 is below the checkpoint's 64 steps."
    capo = script("capo_discrete")
    with pytest.raises(
        SystemExit,
        match=r"error: --resume: .*checkpoint.pt is not a checkpoint of capo_discrete.py \(it is of ppo_discrete.py\).",
    ):
        capo.main(
            dataclasses.replace(
                capo.Args(run_dir=str(tmp_path), run_name="r"), **tiny("capo_discrete"), total_timesteps=64, resume=True
            )
        )
    path.write_bytes(b"not a checkpoint")
    assert refusal() == f"error: --resume: {path} cannot be read (UnpicklingError); it is damaged or not a checkpoint."
    result = subprocess.run(
        [sys.executable, "ppo_discrete.py", "--resume", "--run-dir", str(tmp_path), "--run-name", "r"],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 1 and result.stderr.count("\n") == 1 and "Traceback" not in result.stderr


def test_resume_continues_with_a_larger_budget(tmp_path):
    m = script("ppo_discrete")
    args = dataclasses.replace(
        m.Args(run_dir=str(tmp_path), run_name="r"), **tiny("ppo_discrete"), total_timesteps=64, checkpoint_every=32
    )
    m.main(args)
    m.main(dataclasses.replace(args, total_timesteps=128, resume=True))
    assert [s for s, _ in read_scalars(tmp_path / "r")["charts/learning_rate"]] == [32, 64, 96, 128]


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


def fake_wandb(monkeypatch) -> dict:
    """A stand-in for the wandb package: run id -> the points sent to that run, in the order they were sent."""
    sent = {}

    class Run:
        def __init__(self, name, id=None, **_):
            self.id = id or name
            sent.setdefault(self.id, [])

        def define_metric(self, *a, **k):
            pass

        def log(self, point):
            sent[self.id].append(point)

        def finish(self):
            pass

    monkeypatch.setitem(sys.modules, "wandb", types.SimpleNamespace(init=Run))
    return sent


def test_a_killed_attempt_sends_wandb_nothing_past_its_checkpoint(tmp_path, monkeypatch):
    """W&B points wait for the next checkpoint (or the end): a resumed run's W&B history is its TensorBoard one,
    each step once, never a killed attempt's points beyond the checkpoint it resumed from."""
    sent = fake_wandb(monkeypatch)
    m, args = args_for("capo_discrete", tmp_path, track=True, checkpoint_every=128)  # 64 steps per iteration
    with monkeypatch.context() as mp:
        killed_after_checkpoint(m, mp, 3)  # killed at step 192; its last checkpoint is step 128's
        with pytest.raises(KeyboardInterrupt):
            m.main(args)
    steps = [p["global_step"] for p in sent["run1"]]
    assert 128 in steps and max(steps) == 128
    m.main(dataclasses.replace(args, resume=True))
    tb = read_scalars(tmp_path / "run1")
    for tag in ("losses/value_loss", "charts/episodic_return", "capo/omega_mean"):
        points = [(p["global_step"], p[tag]) for p in sent["run1"] if tag in p]
        assert [s for s, _ in points] == [s for s, _ in tb[tag]], tag
        assert [v for _, v in points] == pytest.approx([v for _, v in tb[tag]], rel=1e-6), tag
    assert max(p["global_step"] for p in sent["run1"]) == 256
