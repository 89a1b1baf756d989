"""scripts/rekey.py: what counts as the same training, where each old definition went, and a re-key that writes only
what a proof of the code now here covers."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import rekey  # noqa: E402

from sweep import plan as benchmark_plan  # noqa: E402
from sweep import store as benchmark_store  # noqa: E402


def test_same_means_bit_for_bit_with_nan_equal_to_nan():
    a = {
        1: {"params": [{"w": torch.tensor([1.0, 2.0])}], "scalars": {"r": {"losses/x": [(1, 0.5), (2, float("nan"))]}}}
    }
    same, values = rekey.same_dump(
        a,
        {
            1: {
                "params": [{"w": torch.tensor([1.0, 2.0])}],
                "scalars": {"r": {"losses/x": [(1, 0.5), (2, float("nan"))]}},
            }
        },
    )
    assert same and values == 6  # two parameters, two (step, value) pairs
    ulp = {
        1: {
            "params": [{"w": torch.tensor([1.0, torch.nextafter(torch.tensor(2.0), torch.tensor(3.0)).item()])}],
            "scalars": a[1]["scalars"],
        }
    }
    assert rekey.same_dump(a, ulp)[0] is False  # one unit in the last place of one parameter
    fewer = {1: {"params": a[1]["params"], "scalars": {"r": {"losses/x": [(1, 0.5)]}}}}
    assert rekey.same_dump(a, fewer)[0] is False
    assert rekey.same_dump({"x": torch.tensor([1.0])}, {"x": torch.tensor([1.0], dtype=torch.float64)})[0] is False


def test_each_old_definition_is_found_in_the_script_or_its_module(tmp_path):
    """Against this very tree, everything is where it is and the same; a moved definition that changed is listed."""
    for s in rekey.SCRIPTS:
        shutil.copy(ROOT / s, tmp_path / s)
    for module in ("machinery.py", "harness.py"):
        shutil.copy(ROOT / module, tmp_path / module)
    trees = rekey.compare_definitions(tmp_path)
    assert trees["changed"] == [] and trees["same"] == len(trees["rows"]) > 5 * 10
    # as if the old a2c.py had held its own clip10 (moved to machinery.py since) in another form, and ppo_discrete.py the same one
    (tmp_path / "a2c.py").write_text(
        (tmp_path / "a2c.py").read_text() + "\n\ndef clip10(x):\n    return np.clip(x, -10.0, 10.0)\n"
    )
    (tmp_path / "ppo_discrete.py").write_text(
        (tmp_path / "ppo_discrete.py").read_text() + "\n\ndef clip10(x: np.ndarray) -> np.ndarray:\n"
        "    return np.minimum(np.maximum(x, -10.0), 10.0)  # a comment is not code\n"
    )
    trees = rekey.compare_definitions(tmp_path)
    assert trees["changed"] == ["a2c.py: clip10 (machinery.py)"]
    assert {"script": "ppo_discrete.py", "name": "clip10", "now_in": "machinery.py", "same": True} in trees["rows"]


def proof_and_store(tmp_path, outcome="same"):
    """A store of two runs of ppo_discrete.py (one made by the proof's old code, one by yet another) and a proof."""
    run = benchmark_plan.Run("CartPole-v1", "ppo", 1, "ppo_discrete.py", ("--total-timesteps", "500000"))
    meta = {**benchmark_store.fingerprint(run), "script_code_sha256": "ab" * 32, "code_hash_scheme": 2}
    store = tmp_path / "store"
    for seed, digest in ((1, "ab" * 32), (2, "cd" * 32)):
        path = store / "CartPole-v1" / "ppo" / f"seed{seed}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(
            json.dumps({"returns": [[1, 2.0]], "meta": {**meta, "seed": seed, "script_code_sha256": digest}})
        )
    now = {s: rekey.tree_sha256(ROOT / s) for s in rekey.SCRIPTS}
    proof = {
        "all_same": outcome == "same",
        "old_hashes": {s: "ab" * 32 for s in rekey.SCRIPTS},
        "new_hashes": now,
        "configurations": [{**rekey.settings(meta), "outcome": {"outcome": outcome}}],
    }
    (tmp_path / "proof.json").write_text(json.dumps(proof))
    return store, tmp_path / "proof.json"


def rekey_cli(*argv):
    return subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "rekey.py"), "apply", *map(str, argv)],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_apply_rekeys_the_runs_of_the_old_code_the_proof_covers_and_leaves_the_rest(tmp_path):
    store, proof = proof_and_store(tmp_path)
    before = {p: p.read_bytes() for p in store.rglob("*.json")}
    r = rekey_cli("--proof", proof, "--results-dir", store, "--dry-run")
    assert (
        r.returncode == 0 and "1 run(s) would be re-keyed" in r.stdout and {p: p.read_bytes() for p in before} == before
    ), r.stderr
    r = rekey_cli("--proof", proof, "--results-dir", store)
    assert (
        r.returncode == 0
        and "1 run(s) re-keyed" in r.stdout
        and "seed2.json: not made by the proof's old code" in r.stdout
    )
    first = json.loads((store / "CartPole-v1" / "ppo" / "seed1.json").read_text())["meta"]
    assert first["script_code_sha256"] == rekey.tree_sha256(ROOT / "ppo_discrete.py") and first["code_hash_scheme"] == 3
    assert first["rekeyed"] == [{"proof": str(proof), "old_script_code_sha256": "ab" * 32, "old_code_hash_scheme": 2}]
    assert (store / "CartPole-v1" / "ppo" / "seed2.json").read_bytes() == before[
        store / "CartPole-v1" / "ppo" / "seed2.json"
    ]
    run = benchmark_plan.Run("CartPole-v1", "ppo", 1, "ppo_discrete.py", ("--total-timesteps", "500000"))
    assert benchmark_store.staleness(run, store / "CartPole-v1" / "ppo" / "seed1.json") is None  # current now


@pytest.mark.parametrize(
    "tamper, says",
    [
        (lambda p: p.update(all_same=False), "records configurations that differ; nothing is re-keyed."),
        (
            lambda p: p["new_hashes"].update({"a2c.py": "0" * 64}),
            "proves other code than the scripts now here (a2c.py).",
        ),
    ],
)
def test_apply_refuses_a_proof_that_differs_or_is_of_other_code_and_writes_nothing(tmp_path, tamper, says):
    store, proof = proof_and_store(tmp_path)
    data = json.loads(proof.read_text())
    tamper(data)
    proof.write_text(json.dumps(data))
    before = {p: p.read_bytes() for p in store.rglob("*.json")}
    r = rekey_cli("--proof", proof, "--results-dir", store)
    assert r.returncode == 1 and r.stderr.strip() == f"error: --proof {proof} {says}" and "Traceback" not in r.stderr
    assert {p: p.read_bytes() for p in before} == before


def test_prove_names_an_unknown_commit_in_one_sentence():
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "rekey.py"), "prove", "--old", "nosuchcommit"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 1 and r.stderr.strip() == "error: --old nosuchcommit is not a commit of this repository."
