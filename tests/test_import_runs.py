"""scripts/import_runs.py stores a TensorBoard run under an arm as a record the report reads; scripts/summarize_runs.py
averages other scalars over the final stage. Both refuse what they cannot read with one sentence."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
from reporting import store as report_store  # noqa: E402


def test_import_runs_stores_a_tensorboard_run_under_an_arm(tmp_path):
    m = __import__("ppo_discrete")
    # an empty value, as CleanRL's hf_entity
    m.main(m.Args(total_timesteps=1024, seed=4, run_dir=str(tmp_path / "tb"), run_name="ext", wandb_project_name=""))
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts/import_runs.py"),
            str(tmp_path / "tb/ext"),
            "--arm",
            "cleanrl-ppo",
            "--source",
            "a test",
            "--commit",
            "abc",
            "--results-dir",
            str(tmp_path / "results"),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    data = json.loads((tmp_path / "results/CartPole-v1/cleanrl-ppo/seed4.json").read_text())
    events = [(s, v) for s, v in __import__("conftest").read_scalars(tmp_path / "tb/ext")["charts/episodic_return"]]
    assert [tuple(x) for x in data["returns"]] == [(s, round(v, 3)) for s, v in events]
    assert data["meta"]["args"]["num_steps"] == 128 and data["meta"]["args"]["norm_adv_scope"] == "batch"
    assert data["meta"]["args"]["wandb_project_name"] == ""
    assert data["meta"]["external"] == {"source": "a test", "run": "ext"} and data["meta"]["git_commit"] == "abc"
    report_store.read_result(tmp_path / "results/CartPole-v1/cleanrl-ppo/seed4.json")  # a valid record for the report
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts/import_runs.py"), str(tmp_path), "--arm", "x", "--source", "y"],
        capture_output=True,
        text=True,
    )
    assert (
        r.returncode == 1
        and r.stderr
        == f"error: {tmp_path} has no hyperparameters text; it was not written by CleanRL or these scripts.\n"
    )


def test_summarize_runs_averages_other_scalars_over_the_final_stage(tmp_path):
    from conftest import read_scalars

    m = __import__("ppo_discrete")
    m.main(m.Args(total_timesteps=2048, num_envs=2, num_steps=128, run_dir=str(tmp_path), run_name="s"))
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts/summarize_runs.py"), str(tmp_path / "s"), "--scalars", "losses/grad_norm"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    norms = read_scalars(tmp_path / "s")["losses/grad_norm"]  # steps 256, 512, ..., 2048: the last 30% is after 1433.6
    expected = np.mean([v for step, v in norms if step > 0.7 * 2048])
    assert len([s for s, _ in norms if s > 0.7 * 2048]) == 3
    assert float(r.stdout.splitlines()[1].split()[-1]) == pytest.approx(expected, rel=1e-3)
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts/summarize_runs.py"), str(tmp_path / "s"), "--scalars", "losses/nope"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 1 and r.stderr == f"error: {tmp_path / 's'} has no scalar losses/nope (--scalars).\n"
