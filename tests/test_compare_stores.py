"""scripts/compare_stores.py: a rerun's store against ours, cell by cell; and a rerun on one machine is bit for bit."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import compare_stores  # noqa: E402

from reporting import stats as report_stats  # noqa: E402

SETTINGS = {"total_timesteps": 1000, "gamma": 0.99}


def write_store(store: Path, cells: dict, settings=SETTINGS, code="c0de"):
    """cells: {(env, arm): [final-stage score per seed]}; each run has one episode in the final stage (and one before)."""
    for (env_id, arm), scores in cells.items():
        for seed, v in enumerate(scores, 1):
            path = store / env_id / arm / f"seed{seed}.json"
            path.parent.mkdir(parents=True, exist_ok=True)
            meta = {
                "args": {**settings, "seed": seed},
                "script": "ppo_discrete.py",
                "script_code_sha256": code,
                "wall_time_s": 1.0,
                "sps": 1.0,
                "git_commit": "abc",
            }
            path.write_text(json.dumps({"returns": [[100, -5.0], [900, float(v)]], "meta": meta}))


def run(theirs: Path, ours: Path, *flags):
    return subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "compare_stores.py"),
            "--theirs",
            str(theirs),
            "--ours",
            str(ours),
            *flags,
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )


CELLS = {
    ("CartPole-v1", "ppo"): [10, 12, 14, 16],
    ("CartPole-v1", "capo"): [20, 21, 19, 20],
    ("Acrobot-v1", "ppo"): [-90, -85, -95, -88],
}


def test_two_stores_that_agree(tmp_path):
    write_store(tmp_path / "a", CELLS)
    write_store(tmp_path / "b", CELLS)
    r = run(tmp_path / "a", tmp_path / "b")
    assert r.returncode == 0, r.stderr
    assert "| CartPole-v1 / ppo | 13.00 | 13.00 | +0.00 [-4.47, 4.47] | 4, 4 | 4 of 4 | no |" in r.stdout
    assert (
        "3 cell(s) compared, 0 differ beyond noise at 5% per cell (if none truly differed, about 0.15 of 3 would by chance); "
        "12 of 12 shared seeds identical bit for bit."
    ) in r.stdout


def test_two_stores_that_differ_in_one_cell(tmp_path):
    write_store(tmp_path / "a", CELLS)
    write_store(tmp_path / "b", {**CELLS, ("CartPole-v1", "capo"): [30, 31, 29, 30]})
    results, skipped = compare_stores.compare(compare_stores.Args(theirs=tmp_path / "a", ours=tmp_path / "b"))
    cell = results["CartPole-v1 / capo"]
    a, b = np.array([20, 21, 19, 20.0]), np.array([30, 31, 29, 30.0])
    assert (
        cell["difference"] == -10.0
        and cell["interval"] == list(report_stats.welch_ci(a, b))
        and cell["beyond_noise"] is True
    )
    assert cell["identical_seeds"] == 0 and cell["n_theirs"] == cell["n_ours"] == 4
    assert [c["beyond_noise"] for k, c in results.items() if k != "CartPole-v1 / capo"] == [
        False,
        False,
    ] and skipped == []
    r = run(tmp_path / "a", tmp_path / "b", "--json", str(tmp_path / "cmp.json"))
    assert "| CartPole-v1 / capo | 20.00 | 30.00 | -10.00 [" in r.stdout and "| 4, 4 | 0 of 4 | **yes** |" in r.stdout
    assert "3 cell(s) compared, 1 differ beyond noise at 5% per cell" in r.stdout
    assert json.loads((tmp_path / "cmp.json").read_text())["cells"]["CartPole-v1 / capo"]["beyond_noise"] is True


def test_cells_made_otherwise_or_in_one_store_only_are_named_not_compared(tmp_path):
    write_store(tmp_path / "a", CELLS)
    write_store(
        tmp_path / "b",
        {k: v for k, v in CELLS.items() if k != ("Acrobot-v1", "ppo")},
        settings={**SETTINGS, "gamma": 0.9},
    )
    r = run(tmp_path / "a", tmp_path / "b")
    assert "0 cell(s) compared" in r.stdout
    assert r.stdout.strip().splitlines()[-1] == (
        "Not compared: 3 cell(s): 1 only in --theirs, 2 made with other settings or script "
        "code in the two stores (--json names each)."
    )
    r = run(tmp_path / "a", tmp_path / "b", "--json", str(tmp_path / "cmp.json"))
    named = json.loads((tmp_path / "cmp.json").read_text())["not_compared"]
    assert named[0] == "Acrobot-v1 / ppo: only in --theirs" and len(named) == 3
    assert "CartPole-v1 / capo: made with other settings or script code in the two stores; not compared" in named
    r = run(tmp_path / "nowhere", tmp_path / "b")
    assert (
        r.returncode == 1
        and r.stderr.strip() == f"error: --theirs {tmp_path / 'nowhere'} is not a results store (no such directory)."
    )


def test_a_rerun_on_the_same_machine_repeats_every_run_bit_for_bit(tmp_path):
    """The README's claim, checked: the same sweep twice (fresh processes, same libraries) stores the same returns."""
    for store in ("first", "second"):
        r = subprocess.run(
            [
                sys.executable,
                str(ROOT / "scripts" / "benchmark.py"),
                "--envs",
                "CartPole-v1",
                "--algos",
                "ppo",
                "capo",
                "--seeds",
                "1",
                "2",
                "--total-timesteps",
                "2048",
                "--workers",
                "1",
                "--results-dir",
                str(tmp_path / store),
                "--run-dir",
                str(tmp_path / f"{store}-runs"),
            ],
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert r.returncode == 0, r.stdout + r.stderr
    r = run(tmp_path / "first", tmp_path / "second")
    assert "| CartPole-v1 / capo |" in r.stdout and "| 2, 2 | 2 of 2 | no |" in r.stdout, r.stdout
    assert "4 of 4 shared seeds identical bit for bit." in r.stdout
    evaluation = [
        json.loads((tmp_path / s / "CartPole-v1/ppo/seed2.json").read_text())["evaluation"] for s in ("first", "second")
    ]
    assert evaluation[0] == evaluation[1]


def test_shared_seeds_compares_only_the_seeds_both_stores_hold(tmp_path):
    write_store(tmp_path / "a", {("CartPole-v1", "ppo"): [10, 12, 99], ("Acrobot-v1", "ppo"): [-90]})  # a partial rerun
    # seeds 1, 2 and one ours lacks
    (tmp_path / "a/CartPole-v1/ppo/seed3.json").rename(tmp_path / "a/CartPole-v1/ppo/seed9.json")
    # only a seed ours lacks
    (tmp_path / "a/Acrobot-v1/ppo/seed1.json").rename(tmp_path / "a/Acrobot-v1/ppo/seed5.json")
    write_store(tmp_path / "b", {("CartPole-v1", "ppo"): [10, 12, 40, 44], ("Acrobot-v1", "ppo"): [-90, -85]})
    every = compare_stores.compare(compare_stores.Args(theirs=tmp_path / "a", ours=tmp_path / "b"))[0][
        "CartPole-v1 / ppo"
    ]
    assert (
        every["n_theirs"],
        every["n_ours"],
        every["mean_ours"],
        every["identical_seeds"],
        every["shared_seeds"],
    ) == (3, 4, 26.5, 2, 2)
    results, skipped = compare_stores.compare(
        compare_stores.Args(theirs=tmp_path / "a", ours=tmp_path / "b", shared_seeds=True)
    )
    cell, same = results["CartPole-v1 / ppo"], np.array([10, 12.0])
    assert (cell["n_theirs"], cell["mean_theirs"], cell["n_ours"], cell["mean_ours"], cell["difference"]) == (
        2,
        11.0,
        2,
        11.0,
        0.0,
    )
    assert cell["interval"] == list(report_stats.welch_ci(same, same)) and cell["beyond_noise"] is False
    assert list(results) == ["CartPole-v1 / ppo"] and skipped == [
        "Acrobot-v1 / ppo: no seed in both stores (--shared-seeds); not compared"
    ]
