"""What a researcher brings: custom environments in gymnasium's `module:Env-v0` form, Discrete actions that do not
start at 0, observation spaces the scripts cannot take; and settings that would train wrongly without a word."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ALL, script

ROOT = Path(__file__).resolve().parent.parent
TINY = {
    "ppo": [
        "--total-timesteps",
        "64",
        "--num-envs",
        "2",
        "--num-steps",
        "32",
        "--num-minibatches",
        "2",
        "--update-epochs",
        "1",
    ],
    "a2c": ["--total-timesteps", "40", "--num-envs", "2", "--num-steps", "5"],
}
ENV = {"discrete": "custom_envs:OffsetActions-v0", "continuous": "custom_envs:Line-v0"}


def run(cmd, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT / "tests"))  # custom_envs is importable, not yet imported
    return subprocess.run([sys.executable, *cmd], capture_output=True, text=True, timeout=300, cwd=ROOT, env=env)


@pytest.mark.parametrize(
    "name,env_id", [(n, ENV[n.split("_")[1]]) for n in ALL] + [("a2c", ENV["discrete"]), ("a2c", ENV["continuous"])]
)
def test_custom_module_env_trains_and_evaluates(name, env_id, tmp_path):
    """OffsetActions raises on any action outside {5, 6}: training and evaluation must add the Discrete start."""
    flags = TINY["a2c" if name == "a2c" else "ppo"] + ["--run-dir", str(tmp_path), "--run-name", "r", "--save-model"]
    r = run([f"{name}.py", "--env-id", env_id, *flags], tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    model = tmp_path / "r" / f"{name}.pt"
    for extra in ([], ["--env-id", env_id]):  # the id recorded in the model, and given again by hand
        r = run(["scripts/evaluate.py", "--model", str(model), "--episodes", "2", *extra], tmp_path)
        assert r.returncode == 0 and "over 2 episodes" in r.stdout, r.stderr[-2000:]


@pytest.mark.parametrize("name", ["capo_discrete", "a2c"])  # make_envs and resolve_env_id are machinery.py's
def test_unsupported_observation_spaces_and_missing_module_are_one_sentence(name, tmp_path):
    m = script(name)
    import custom_envs  # noqa: F401  registers DictObs-v0 and DiscreteObs-v0 in this process

    for env_id, words in [
        ("DictObs-v0", "--env-id DictObs-v0 has Dict observations; these scripts need Box (array) ones."),
        ("DiscreteObs-v0", "--env-id DiscreteObs-v0 has Discrete observations; these scripts need Box (array) ones."),
        ("no_such_module:Env-v0", "--env-id no_such_module:Env-v0: module no_such_module cannot be imported"),
        ("custom_envs:NoSuchEnv-v0", "--env-id custom_envs:NoSuchEnv-v0 is not a registered gymnasium environment."),
    ]:
        with pytest.raises(SystemExit) as err:
            m.main(m.Args(env_id=env_id, run_dir=str(tmp_path)))
        assert str(err.value.code).startswith("error: " + words), env_id
    assert not any(tmp_path.iterdir())


def test_cli_of_an_unsupported_space_has_no_traceback(tmp_path):
    r = run(["ppo_discrete.py", "--env-id", "custom_envs:DictObs-v0", "--run-dir", str(tmp_path)], tmp_path)
    assert (
        r.returncode == 1
        and r.stderr
        == "error: --env-id custom_envs:DictObs-v0 has Dict observations; these scripts need Box (array) ones.\n"
    )


def test_observations_of_more_than_one_dimension_are_refused_in_one_sentence():
    import gymnasium as gym

    class Image(gym.Env):
        observation_space, action_space = gym.spaces.Box(0, 1, (2, 3)), gym.spaces.Discrete(2)

    gym.register("ImageObs-v0", entry_point=Image)
    with pytest.raises(SystemExit, match=r"these scripts need flat Box ones \(one dimension\)"):
        script("capo_discrete").make_envs("ImageObs-v0", 1)
