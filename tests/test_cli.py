"""Bad input stops before training with one sentence naming the flag, exit code 1, and no traceback."""

import subprocess
import sys

import pytest
from conftest import ALL, CAPO, script

# was ignored
BAD = [  # (flags, words the message must contain)
    (["--env-id", "NoSuchEnv-v9"], "--env-id NoSuchEnv-v9 is not a registered"),
    (["--num-minibatches", "3"], "--num-minibatches 3 does not divide"),
    (["--total-timesteps", "10"], "--total-timesteps 10 is smaller than one batch"),
    (["--learning-rate", "0"], "--learning-rate must be positive"),
    (["--learning-rate", "-1e-3"], "--learning-rate must be positive"),
    (["--num-envs", "0"], "--num-envs must be at least 1"),
    (["--gamma", "1.5"], "--gamma must lie in [0, 1]"),
    (["--learning-rate", "inf"], "--learning-rate must be positive and finite (got inf)"),
    (["--learning-rate", "nan"], "--learning-rate must be positive and finite (got nan)"),
    (["--max-grad-norm", "-0.5"], "--max-grad-norm must be positive (got -0.5)"),  # was gradient ascent
    (["--vf-coef", "-0.5"], "--vf-coef must be non-negative and finite (got -0.5)"),
    (["--ent-coef", "-0.01"], "--ent-coef must be non-negative and finite (got -0.01)"),
    (["--clip-coef", "1.0"], "--clip-coef must lie in (0, 1) (got 1.0)"),
    (["--target-kl", "0"], "--target-kl must be positive (got 0.0)"),
    (["--adv-clip", "2", "--no-norm-adv"], "--adv-clip clips normalised advantages; it needs --norm-adv."),
    (
        [
            "--norm-adv-scope",
            "minibatch",
            "--num-envs",
            "1",
            "--num-steps",
            "4",
            "--num-minibatches",
            "4",
            "--total-timesteps",
            "4",
        ],
        "--norm-adv-scope minibatch needs minibatches of at least 2 samples.",
    ),
    (["--num-seeds", "0"], "--num-seeds must be at least 1 (got 0)."),
    (["--num-seeds", "2", "--capture-video"], "--capture-video films a single run; it needs --num-seeds 1."),
    (
        ["--num-seeds", "2", "--run-name", "mine"],
        "--run-name names one run; with --num-seeds it needs a {seed} placeholder",
    ),
    (
        ["--num-seeds", "2", "--target-kl", "0.02"],
        "--target-kl ends each run's epochs at its own point; it needs --num-seeds 1.",
    ),
]
CAPO_BAD = [
    (["--lambda-s", "0.99"], "--lambda-s 0.99 must not exceed --lambda-l 0.97"),
    (["--eps-min", "0.3"], "--eps-min 0.3 must not exceed --eps-max 0.25"),
    (["--window", "0"], "--window must be at least 1"),
    (["--eps-max", "1.0"], "--eps-max must be below 1 (got 1.0)"),
]
WRONG_KIND = {"discrete": ("BipedalWalker-v3", "needs Discrete ones"), "continuous": ("CartPole-v1", "needs Box ones")}


def cli(name, flags, tmp_path):
    return subprocess.run(
        [sys.executable, f"{name}.py", "--run-dir", str(tmp_path), *flags], capture_output=True, text=True, timeout=120
    )


def parse(m, flags):
    import tyro

    return tyro.cli(m.Args, args=flags)


@pytest.mark.parametrize("name", ALL)
def test_bad_settings_stop_with_a_sentence(name, tmp_path):
    m = script(name)
    cases = BAD + (CAPO_BAD if name in CAPO else [])
    for flags, words in cases:
        with pytest.raises(SystemExit) as err:
            m.main(parse(m, flags + ["--run-dir", str(tmp_path)]))
        assert words in str(err.value.code) and str(err.value.code).startswith("error: "), flags
    env_id, words = WRONG_KIND[name.split("_")[1]]
    with pytest.raises(SystemExit, match=words):
        m.main(parse(m, ["--env-id", env_id, "--run-dir", str(tmp_path)]))
    assert not any(tmp_path.iterdir())  # nothing was trained or logged


@pytest.mark.parametrize("name", ["capo_discrete", "ppo_continuous"])
def test_cli_exit_code_and_no_traceback(name, tmp_path):
    for flags in (["--env-id", "NoSuchEnv-v9"], ["--num-minibatches", "3"]):
        result = cli(name, flags, tmp_path)
        assert result.returncode == 1
        assert "Traceback" not in result.stderr and result.stderr.strip().count("\n") == 0
        assert result.stderr.startswith("error: --")


def test_paper_ids_map_to_v3_with_a_notice(tmp_path):
    result = cli(
        "capo_discrete",
        [
            "--env-id",
            "LunarLander-v2",
            "--total-timesteps",
            "64",
            "--num-envs",
            "1",
            "--num-steps",
            "64",
            "--num-minibatches",
            "1",
            "--update-epochs",
            "1",
        ],
        tmp_path,
    )
    assert result.returncode == 0, result.stderr
    assert (
        result.stdout.splitlines()[0]
        == "note: LunarLander-v2 is not in gymnasium 1.x; running its successor LunarLander-v3."
    )
    assert [p.name.split("__")[0] for p in tmp_path.iterdir()] == ["LunarLander-v3"]
