"""Bad input stops before training with one sentence naming the flag, exit code 1, and no traceback; --track logs each
seed to its own (offline) W&B run, and without wandb installed names the extra to install."""

import glob
import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ALL, CAPO, args_for, read_scalars, script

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


def wandb_records(path):
    """The records of an offline W&B run file (LevelDB-log framing of protobuf records)."""
    from wandb.proto import wandb_internal_pb2 as pb

    data, pos, buf = Path(path).read_bytes(), 7, b""
    assert data[:4] == b":W&B"
    while pos + 7 <= len(data):
        left = 32768 - pos % 32768
        if left < 7:
            pos += left
            continue
        _, length, kind = struct.unpack("<IHB", data[pos : pos + 7])
        if length == 0 and kind == 0:
            pos += left
            continue
        buf, pos = buf + data[pos + 7 : pos + 7 + length], pos + 7 + length
        if kind in (1, 4):  # a full record, or the last piece of one
            record = pb.Record()
            record.ParseFromString(buf)
            yield record
            buf = b""


def test_track_logs_each_seed_to_its_own_offline_wandb_run(tmp_path, monkeypatch):
    wandb = pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_DIR", str(tmp_path))
    monkeypatch.setenv("WANDB_SILENT", "true")
    m, args = args_for("capo_discrete", tmp_path / "runs", num_seeds=2, track=True)
    m.main(args)
    # run.finish() can return before W&B's service has written the run's file (one in ~4 runs, a 7-byte file here);
    # a real process flushes at exit, and teardown is that exit's flush
    wandb.teardown()
    runs = {}
    for f in glob.glob(str(tmp_path / "wandb" / "offline-run-*" / "run-*.wandb")):
        name, rows = None, []
        for r in wandb_records(f):
            kind = r.WhichOneof("record_type")
            if kind == "run":
                name = r.run.display_name
            elif kind == "history":
                rows.append({i.key or "/".join(i.nested_key): json.loads(i.value_json) for i in r.history.item})
        runs[name] = rows
    assert sorted(runs) == ["run1", "run2"]
    for name, rows in runs.items():
        tb = read_scalars(tmp_path / "runs" / name)
        for tag in ("losses/value_loss", "capo/omega_mean", "charts/episodic_return"):
            logged = [(row["global_step"], row[tag]) for row in rows if tag in row]
            assert [s for s, _ in logged] == [s for s, _ in tb[tag]]
            assert np.allclose([v for _, v in logged], [v for _, v in tb[tag]], rtol=1e-6)


def test_track_without_wandb_names_the_extra(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "wandb", None)
    m, args = args_for("ppo_discrete", tmp_path, track=True)
    with pytest.raises(SystemExit, match=r'--track needs the wandb package: pip install -e "\.\[track\]"'):
        m.main(args)
