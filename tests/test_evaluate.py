"""scripts/evaluate.py and --capture-video: a saved model acts as it did in memory, statistics survive, bad files
stop with one sentence."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import needs_video, script

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import evaluate  # noqa: E402

CASES = [
    ("capo_discrete", "CartPole-v1"),
    ("ppo_continuous", "Pendulum-v1"),
    ("a2c", "Pendulum-v1"),
    ("a2c", "CartPole-v1"),
]


def train_and_save(name, env_id, tmp_path):
    m = script(name)
    args = dataclasses.replace(
        m.Args(),
        env_id=env_id,
        run_dir=str(tmp_path),
        run_name="run",
        save_model=True,
        total_timesteps=512,
        num_envs=2,
        num_steps=128,
        norm_obs=True,
    )
    if hasattr(args, "num_minibatches"):
        args = dataclasses.replace(args, num_minibatches=4, update_epochs=1)
    return m.main(args)[0], tmp_path / "run" / f"{name}.pt"


@pytest.mark.parametrize("name,env_id", CASES)
def test_round_trip_reproduces_actions_and_statistics(name, env_id, tmp_path):
    agent, path = train_and_save(name, env_id, tmp_path)
    saved = evaluate.read_header(path)
    module = evaluate.load_script(saved["script"])
    envs = module.make_envs(env_id, 1)
    loaded, rms = evaluate.load_agent(path, saved, envs, module)
    x = torch.randn(32, envs.single_observation_space.shape[0])
    assert torch.equal(evaluate.policy_action(loaded, x, True), evaluate.policy_action(agent, x, True))
    torch.manual_seed(5)
    sampled = evaluate.policy_action(agent, x, False)
    torch.manual_seed(5)
    assert torch.equal(evaluate.policy_action(loaded, x, False), sampled)
    # the statistics saw the 2 reset observations and 2 x 256 steps' observations
    assert rms.count == pytest.approx(514 + 1e-4)
    assert np.array_equal(rms.mean, saved["obs_rms"]["mean"].numpy()) and rms.mean.any()
    obs = np.random.randn(3, x.shape[1])
    assert np.allclose(rms.normalize(obs), np.clip((obs - rms.mean) / np.sqrt(rms.var + 1e-8), -10, 10))


def test_evaluate_writes_json_and_is_seeded(tmp_path):
    _, path = train_and_save("ppo_discrete", "CartPole-v1", tmp_path)
    first = evaluate.main(evaluate.Args(model=path, episodes=3, seed=1))
    written = json.loads(path.with_suffix(".eval.json").read_text())
    assert written["returns"] == first["returns"] and len(first["returns"]) == 3
    assert written["mean_return"] == pytest.approx(np.mean(first["returns"]))
    assert evaluate.main(evaluate.Args(model=path, episodes=3, seed=1))["returns"] == first["returns"]


def cli(args, cwd):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=cwd, timeout=300)


@needs_video
def test_capture_video_writes_a_video(tmp_path):
    result = cli(
        [
            str(ROOT / "capo_discrete.py"),
            "--capture-video",
            "--total-timesteps",
            "256",
            "--num-envs",
            "2",
            "--num-steps",
            "128",
            "--run-name",
            "vid",
            "--save-model",
        ],
        tmp_path,
    )
    assert result.returncode == 0, result.stderr
    assert any(p.stat().st_size > 1000 for p in (tmp_path / "videos" / "vid").glob("*.mp4"))
    result = cli(
        [
            str(ROOT / "scripts/evaluate.py"),
            "--model",
            "runs/vid/capo_discrete.pt",
            "--episodes",
            "1",
            "--capture-video",
        ],
        tmp_path,
    )
    assert result.returncode == 0, result.stderr
    assert any(p.stat().st_size > 1000 for p in (tmp_path / "videos" / "eval__capo_discrete").glob("*.mp4"))


def test_bad_model_files(tmp_path):
    _, path = train_and_save("capo_discrete", "CartPole-v1", tmp_path)
    (tmp_path / "corrupt.pt").write_bytes(b"not a torch file")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "foreign.pt")
    cases = [
        (["--model", "missing.pt"], "error: --model missing.pt does not exist."),
        (["--model", "corrupt.pt"], "error: --model corrupt.pt is not a model file"),
        (["--model", "foreign.pt"], "error: --model foreign.pt was not saved by one of"),
        (
            ["--model", str(path), "--env-id", "Acrobot-v1"],
            "does not match the environment's spaces (observations 6, actions 3)",
        ),
        (["--model", str(path), "--env-id", "Pendulum-v1"], "has Box actions; this script needs Discrete ones."),
    ]
    for flags, words in cases:
        result = cli([str(ROOT / "scripts/evaluate.py"), *flags], tmp_path)
        assert result.returncode == 1 and words in result.stderr and "Traceback" not in result.stderr, (
            flags,
            result.stderr,
        )
