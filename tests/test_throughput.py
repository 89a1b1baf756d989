"""Smoke test of the throughput benchmark: it runs and prints a well-formed table (the figures are not judged here);
the packing benchmark's arithmetic on given wall times, the commands it times, and its refusals."""

import json
import subprocess
import sys
from pathlib import Path

import pytest


def test_smoke_throughput_table(tmp_path):
    out = tmp_path / "t.json"
    r = subprocess.run(
        [
            sys.executable,
            "scripts/throughput.py",
            "--envs",
            "CartPole-v1",
            "--algos",
            "capo",
            "ppo",
            "--iterations",
            "1",
            "--raw-steps",
            "256",
            "--repeats",
            "1",
            "--num-seeds",
            "1",
            "2",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[0].split()[:5] == ["env", "script", "backend", "seeds", "train"] and len(lines) == 5
    assert lines[1].split()[:4] == ["CartPole-v1", "capo_discrete.py", "gymnasium", "1"]
    rows = json.loads(out.read_text())
    assert [(r["script"], r["num_seeds"]) for r in rows] == [
        ("capo_discrete.py", 1),
        ("capo_discrete.py", 2),
        ("ppo_discrete.py", 1),
        ("ppo_discrete.py", 2),
    ]
    for row in rows:
        assert row["train_sps"] > 0 and row["raw_env_sps"] > 0
        assert abs(sum(row["shares"].values()) - 1) < 0.003  # five shares rounded to 0.001
        assert all(v >= 0 for v in row["shares"].values()), row["shares"]
    assert rows[0]["capo_over_ppo"] == round(rows[0]["train_sps"] / rows[2]["train_sps"], 3)
    assert (
        rows[1]["over_one_seed"] == round(rows[1]["train_sps"] / rows[0]["train_sps"], 3)
        and "over_one_seed" not in rows[0]
    )


def test_packing_speed_from_two_budgets_wall_times(monkeypatch, capsys):
    """scripts/packing_speed.py with the timing replaced: W commands of K seeds each per budget, each one the script's
    own flags (they parse), seeds 1.., 1+K.., budgets of short and long iterations; the speed is the extra steps over
    the extra seconds, runs per hour that speed over the preset's budget. CartPole-v1's capo: 4 envs x 128 steps, 500k."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
    import packing_speed
    import tyro

    from training.loader import load_script

    calls = []

    def fake_timed(commands, logs):
        calls.append(commands)
        return {2: 10.0, 6: 30.0}[int(commands[0][commands[0].index("--total-timesteps") + 1]) // 512]

    monkeypatch.setattr(packing_speed, "timed", fake_timed)
    args = packing_speed.Args(env="CartPole-v1", algo="capo", packings=("1x1", "5x2"), short=2, long=6)
    rows = packing_speed.main(args)
    # 5x2: 10 seeds x 4 extra iterations x 512 steps in 20 extra seconds = 1024 steps/s; x 3600 / 500k = 7.37 runs/h
    assert [(r["aggregate_sps"], r["runs_per_hour"]) for r in rows] == [(102, 0.74), (1024, 7.37)]
    assert len(calls) == 4 and [len(c) for c in calls] == [1, 1, 2, 2]
    module = load_script("capo_discrete.py")
    for command, seed in zip(calls[3], (1, 6)):
        parsed = tyro.cli(module.Args, args=command[2:])
        assert (parsed.num_seeds, parsed.seed, parsed.total_timesteps) == (5, seed, 6 * 512)
    assert capsys.readouterr().out.strip().endswith("fastest: --seeds-per-process 5 --workers 2")
    monkeypatch.setattr(packing_speed, "timed", lambda commands, logs: 5.0)  # both budgets alike: refused
    with pytest.raises(SystemExit, match="1x1: 6 iterations took no longer than 2"):
        packing_speed.main(args)


@pytest.mark.parametrize(
    "flags,message",
    [
        (["--packings", "1x1", "5y2"], "error: --packings 5y2: expected KxW with two positive integers, e.g. 5x2."),
        (["--short", "3", "--long", "3"], "error: --short 3 must be at least 1 and below --long 3."),
    ],
)
def test_packing_speed_refuses_bad_flags_before_running_anything(flags, message):
    r = subprocess.run(
        [sys.executable, "scripts/packing_speed.py", "--env", "CartPole-v1", "--algo", "capo", *flags],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode != 0 and r.stderr.strip() == message and r.stdout == ""
