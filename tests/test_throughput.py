"""Smoke tests of the throughput and packing benchmarks: they run and print well-formed tables (the figures are not
judged here), and the packing benchmark refuses bad packings in one sentence."""

import json
import subprocess
import sys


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


def test_smoke_packing_speed_rows_and_refusals(tmp_path):
    """scripts/packing_speed.py on CartPole-v1 at 1 and 12 iterations: one row per packing, runs per hour from its
    steps per second and the preset's 500k budget; a malformed packing is refused before anything runs."""
    out = tmp_path / "p.json"
    cmd = [sys.executable, "scripts/packing_speed.py", "--env", "CartPole-v1", "--algo", "capo", "--short", "1"]
    r = subprocess.run(
        [*cmd, "--long", "12", "--packings", "1x1", "2x2", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    rows = json.loads(out.read_text())["rows"]
    assert [(x["seeds_per_process"], x["workers"]) for x in rows] == [(1, 1), (2, 2)]
    for x in rows:
        assert x["aggregate_sps"] > 0 and abs(x["runs_per_hour"] - 3600 * x["aggregate_sps"] / 500_000) <= 0.011
    assert r.stdout.strip().splitlines()[-1].startswith("fastest: --seeds-per-process ")
    bad = subprocess.run([*cmd, "--long", "2", "--packings", "1x1", "5y2"], capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and bad.stderr.strip() == (
        "error: --packings 5y2: expected KxW with two positive integers, e.g. 5x2."
    )
    assert "Traceback" not in bad.stderr and "K=1" not in bad.stdout  # refused before 1x1 was measured
    short = subprocess.run([*cmd, "--long", "1"], capture_output=True, text=True, timeout=60)
    assert short.returncode != 0 and "--short 1 must be at least 1 and below --long 1" in short.stderr
