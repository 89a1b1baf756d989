"""Smoke test of the throughput benchmark: it runs and prints a well-formed table (the figures are not judged here)."""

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
