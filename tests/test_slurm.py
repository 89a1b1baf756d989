"""The generated SLURM array job: its script is bash and names every run once; and end to end on a real single-node
SLURM (Debian's slurm-wlm, which .ci/run installs): munged, slurmctld and slurmd started on this host by the fixture and
stopped by their pid files afterwards; a 2-task tiny sweep submitted with sbatch; both result files appear and the
report reads them."""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import report  # noqa: E402
from conftest import run_benchmark  # noqa: E402

DAEMONS = ("munged", "slurmctld", "slurmd", "sbatch", "sinfo")
# the end-to-end test only: the script's own checks need bash alone
needs_slurm = pytest.mark.skipif(
    any(shutil.which(d) is None for d in DAEMONS) or os.geteuid() != 0,
    reason="needs Debian's slurm-wlm (apt-get install -y slurm-wlm) and root; .ci/run installs it",
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(check, seconds, what):
    deadline = time.time() + seconds
    while time.time() < deadline:
        if check():
            return
        time.sleep(0.5)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def slurm(tmp_path):
    """A one-node cluster on this host; yields the environment for its client commands."""
    d = tmp_path / "slurm"
    for sub in ("state", "spool", "munge"):
        (d / sub).mkdir(parents=True)
    os.chmod(d / "munge", 0o700)
    key, sock = d / "munge" / "munge.key", d / "munge" / "munge.socket"
    key.write_bytes(os.urandom(1024))
    os.chmod(key, 0o400)
    host, cpus = socket.gethostname().split(".")[0], os.cpu_count() or 1
    conf = d / "slurm.conf"
    conf.write_text(
        "\n".join(
            [
                "ClusterName=capotest",
                f"SlurmctldHost={host}(127.0.0.1)",
                "SlurmUser=root",
                "SlurmdUser=root",
                f"SlurmctldPort={free_port()}",
                f"SlurmdPort={free_port()}",
                "AuthType=auth/munge",
                "CredType=cred/munge",
                f"AuthInfo=socket={sock}",
                f"StateSaveLocation={d / 'state'}",
                f"SlurmdSpoolDir={d / 'spool'}",
                f"SlurmctldPidFile={d / 'slurmctld.pid'}",
                f"SlurmdPidFile={d / 'slurmd.pid'}",
                f"SlurmctldLogFile={d / 'slurmctld.log'}",
                f"SlurmdLogFile={d / 'slurmd.log'}",
                "ProctrackType=proctrack/linuxproc",
                "TaskPlugin=task/none",
                "SelectType=select/cons_tres",
                "SelectTypeParameters=CR_CPU",
                "SchedulerType=sched/backfill",
                "ReturnToService=2",
                "MpiDefault=none",
                "JobAcctGatherType=jobacct_gather/none",
                f"NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} State=UNKNOWN",
                f"PartitionName=test Nodes={host} Default=YES MaxTime=INFINITE State=UP",
                "",
            ]
        )
    )
    env = dict(os.environ, SLURM_CONF=str(conf))
    pids = {"munged": d / "munged.pid", "slurmctld": d / "slurmctld.pid", "slurmd": d / "slurmd.pid"}
    try:
        subprocess.run(
            [
                "munged",
                "--force",
                f"--key-file={key}",
                f"--socket={sock}",
                f"--pid-file={pids['munged']}",
                f"--log-file={d / 'munged.log'}",
                f"--seed-file={d / 'munge' / 'seed'}",
            ],
            check=True,
            env=env,
        )
        subprocess.run(["slurmctld", "-f", str(conf)], check=True, env=env)
        subprocess.run(["slurmd", "-f", str(conf)], check=True, env=env)
        wait_for(
            lambda: (
                subprocess.run(["sinfo", "-h", "-o", "%T"], capture_output=True, text=True, env=env).stdout.strip()
                == "idle"
            ),
            60,
            "the node to be idle",
        )
        yield env
    finally:
        for pid_file in reversed(pids.values()):
            if pid_file.exists():
                try:
                    os.kill(int(pid_file.read_text().strip()), signal.SIGTERM)
                except (ValueError, ProcessLookupError):
                    pass
        for name in ("slurmctld.log", "slurmd.log"):
            if (d / name).exists():
                print(name, (d / name).read_text()[-3000:])


@needs_slurm
def test_generated_array_job_runs_on_slurm(slurm, tmp_path):
    script = tmp_path / "out dir" / "sweep.sbatch"  # a space in the path: everything must be quoted
    script.parent.mkdir()
    results, runs = tmp_path / "results", tmp_path / "run dir"
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts/benchmark.py"),
            "--envs",
            "CartPole-v1",
            "--algos",
            "ppo",
            "--seeds",
            "1",
            "2",
            "--total-timesteps",
            "1024",
            "--results-dir",
            str(results),
            "--run-dir",
            str(runs),
            "--slurm",
            str(script),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    submit = subprocess.run(["sbatch", "--wait", str(script)], capture_output=True, text=True, env=slurm, timeout=600)
    assert submit.returncode == 0, (
        submit.stdout + submit.stderr + "".join(p.read_text() for p in runs.glob("slurm-*.out"))
    )
    assert len(list(runs.glob("slurm-*.out"))) == 1  # one array task: both seeds in one process
    assert sorted(p.relative_to(results).as_posix() for p in results.rglob("*.json")) == [
        "CartPole-v1/ppo/seed1.json",
        "CartPole-v1/ppo/seed2.json",
    ]
    out = tmp_path / "R.md"
    report.main(
        report.Args(
            results_dir=results,
            out=out,
            figures_dir=tmp_path / "fig",
            envs=("CartPole-v1",),
            algos=("ppo",),
            seeds=(1, 2),
        )
    )
    text = out.read_text()
    assert (
        "## Missing runs\n\nnone" in text
        and "| CartPole-v1 | ppo | 1 | 1024 |" in text
        and "| CartPole-v1 | ppo | 2 | 1024 |" in text
    )
    meta = json.loads((results / "CartPole-v1/ppo/seed2.json").read_text())["meta"]
    assert meta["args"]["seed"] == 2 and meta["process"]["seeds"] == [1, 2]


def test_slurm_script_is_bash_and_names_every_run_once(tmp_path):
    path = tmp_path / "sweep.sbatch"
    for per_process, array, names in [
        (
            1,
            "0-11",
            [
                f"{e}__{a}__seed{s}"
                for e in ("CartPole-v1", "BipedalWalker-v3")
                for a in ("capo", "ppo", "a2c")
                for s in (1, 2)
            ],
        ),
        (6, "0-5", [f"{e}__{a}__seed1-2" for e in ("CartPole-v1", "BipedalWalker-v3") for a in ("capo", "ppo", "a2c")]),
    ]:
        r = run_benchmark(
            tmp_path,
            "--envs",
            "CartPole-v1",
            "BipedalWalker-v3",
            "--seeds",
            "1",
            "2",
            "--slurm",
            str(path),
            "--seeds-per-process",
            str(per_process),
        )
        assert r.returncode == 0, r.stderr
        text = path.read_text()
        assert subprocess.run(["bash", "-n", str(path)]).returncode == 0
        assert f"#SBATCH --array={array}\n" in text and '--only-index "$SLURM_ARRAY_TASK_ID"' in text
        assert f"--seeds-per-process {per_process}" in text
        assert all(text.count(f": {n}\n") == 1 for n in names)
    assert not (tmp_path / "results").exists()  # nothing ran
