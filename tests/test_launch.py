"""Jobs through submitit: the Slurm parameters and command (a fake sbatch, no cluster), the seed blocks, the
checkpointing hook; marked slow: a reproduction as local jobs agrees with the inline one, a killed job resumes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("submitit")

from rararl_jax import launch  # noqa: E402
from rararl_jax.cli import train_main  # noqa: E402
from rararl_jax.config import ConfigError, load_config, save_config  # noqa: E402
from rararl_jax.rundir import RunDir, RunError  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def fake_slurm(tmp_path, monkeypatch):
    """``srun`` and ``sbatch`` on PATH: sbatch keeps the script it was given and answers a job id."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "sbatch").write_text(f'#!/bin/sh\ncp "$1" {tmp_path}/sbatch.sh\necho "Submitted batch job 4242"\n')
    (bin_dir / "srun").write_text("#!/bin/sh\nexit 0\n")
    for tool in ("sbatch", "srun"):
        (bin_dir / tool).chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    return tmp_path / "sbatch.sh"


def test_train_on_slurm_submits_the_run_with_the_slurm_options(fake_slurm, tmp_path, capsys):
    from submitit.core.utils import DelayedSubmission

    out = tmp_path / "runs" / "bsdqn"
    rc = train_main(["--config", "bsdqn", "--scale", "smoke", "--seeds", "2", "--out", str(out), "--set",
                     "train.total_steps=960", "--launcher", "slurm", "--slurm-partition", "gpu",
                     "--slurm-gpus-per-job", "2", "--slurm-time", "90", "--slurm-opt", "account=rl",
                     "--slurm-opt", "constraint=a100", "--slurm-opt=mem_gb=40", "--wandb", "proj"])
    assert rc == 0
    printed = capsys.readouterr().out
    log = tmp_path / "runs" / "jobs" / "4242" / "4242_0_log.out"
    assert f"submitted job 4242 (slurm): training {out}; log {log}" in printed
    script = fake_slurm.read_text()
    for line in ("--partition=gpu", "--gpus-per-node=2", "--time=90", "--account=rl", "--constraint=a100",
                 "--mem=40GB", "--nodes=1", "--ntasks-per-node=1", "--signal=USR2@90", "--job-name=rararl-bsdqn"):
        assert f"#SBATCH {line}\n" in script, line
    assert "-m submitit.core._submit" in script
    command = DelayedSubmission.load(tmp_path / "runs" / "jobs" / "4242" / "4242_submitted.pkl").function
    assert isinstance(command, launch.Command) and command.module == "rararl_jax.train"
    assert command.command()[1:] == ["-u", "-m", "rararl_jax.train", "--config", "bsdqn", "--scale", "smoke",
                                     "--seeds", "2", "--set", "train.total_steps=960", "--wandb", "proj",
                                     "--out", str(out), "--or-resume"]
    assert not out.exists()  # nothing trains here


def test_slurm_options_map_to_submitit_parameters():
    params = launch.slurm_parameters(launch.Options("slurm", "a100", 4, 30, ("qos=high", "cpus_per_task=8",
                                                                              "gres=gpu:4", "mail-type=END", "licenses=fluent:2")), "j")
    assert params == {"name": "j", "nodes": 1, "tasks_per_node": 1, "gpus_per_node": 4, "timeout_min": 30,
                      "slurm_partition": "a100", "slurm_qos": "high", "cpus_per_task": 8, "slurm_gres": "gpu:4",
                      "slurm_mail_type": "END", "slurm_additional_parameters": {"licenses": "fluent:2"}}
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        launch.slurm_parameters(launch.Options("slurm", slurm_opts=("account",)), "j")


def test_slurm_without_slurm_is_one_error_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))  # no srun
    rc = train_main(["--config", "bsdqn", "--scale", "smoke", "--out", str(tmp_path / "r"), "--launcher", "slurm"])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --launcher slurm: ") and "srun" in err[0]


def test_a_job_command_drops_the_launcher_flags_and_resumes_its_run(tmp_path):
    argv = ["--config", "dqn", "--launcher", "local", "--jobs-dir=/x", "--out", "r", "--slurm-opt", "a=b", "--seeds", "2"]
    assert launch.train_argv(argv, tmp_path / "r") == ["--config", "dqn", "--seeds", "2", "--out",
                                                       str((tmp_path / "r").resolve()), "--or-resume"]


def test_seed_blocks_are_the_folders_reproduce_seeds_writes(tmp_path):
    config = load_config("dqn", "smoke")
    blocks = launch.plan_blocks(tmp_path, "dqn", config, 5, 2)
    assert [(b.label, b.first, b.count) for b in blocks] == [("dqn", 0, 2), ("dqn+seeds2-3", 2, 2), ("dqn+seed4", 4, 1)]
    # A run that holds seed 0 already (an earlier reproduction): kept as it is, blocks for the rest.
    held = RunDir(tmp_path / "held" / "dqn")
    held.path.mkdir(parents=True)
    save_config(config, held.config_file)
    held.info_file.write_text(json.dumps({"num_seeds": 1, "first_seed": 0, "seeds": [0]}))
    blocks = launch.plan_blocks(tmp_path / "held", "dqn", config, 4, 2)
    assert [(b.label, b.first, b.count) for b in blocks] == [("dqn", 0, 1), ("dqn+seeds1-2", 1, 2), ("dqn+seed3", 3, 1)]
    assert blocks[0].run.path == held.path
    with pytest.raises(RunError, match="not this reproduction's config dqn"):
        launch.plan_blocks(tmp_path / "held", "dqn", load_config("dqn", "smoke", ["train.gamma=0.5"]), 4, 2)
    with pytest.raises(RunError, match="more than the 0 of"):
        launch.plan_blocks(tmp_path / "held", "dqn", config, 0, 2)


def test_the_checkpointing_hook_stops_the_child_and_returns_the_same_command(tmp_path):
    from submitit.core.utils import DelayedSubmission

    ready = tmp_path / "ready"
    code = (f"import pathlib, signal, sys, time; signal.signal(signal.SIGTERM, lambda *a: sys.exit(143)); "
            f"pathlib.Path({str(ready)!r}).touch(); time.sleep(60)")
    cmd = launch.Command("timeit", ["-n", "1", code], "sleeper")
    cmd.command = lambda: [sys.executable, "-c", code]  # the same Command, its child a sleeper that obeys SIGTERM
    errors: list[BaseException] = []

    def call() -> None:
        try:
            cmd()
        except RuntimeError as err:
            errors.append(err)

    worker = threading.Thread(target=call)
    worker.start()
    while not ready.exists():
        time.sleep(0.05)
    t = time.time()
    again = cmd.checkpoint()
    worker.join(10)
    assert time.time() - t < 10 and not worker.is_alive()
    assert errors and "exited with status 143" in str(errors[0])
    assert isinstance(again, DelayedSubmission) and again.function.argv == cmd.argv
    assert again.function._proc is None and again.function.module == "timeit"


def test_a_recorded_local_job_whose_process_is_gone_is_not_attached(tmp_path):
    book = launch.JobBook(tmp_path, launch.Options("local"))
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    book.jobs["dqn"] = {"job_id": str(proc.pid), "launcher": "local", "stdout": "o", "stderr": "e"}
    assert book.attach("dqn") is None and book.attach("bsdqn") is None


LONGER = ["--set", "train.total_steps=16000", "--set", "train.checkpoint_every=1600", "--set",
          "train.snapshot_every=4000"]  # 100 chunks, long enough to kill one mid-run; 4 snapshots to evaluate


def _trainer_of(run: Path) -> int | None:
    """The pid of the ``python -m rararl_jax.train`` process training ``run`` (None: none now)."""
    for proc in Path("/proc").iterdir():
        try:
            argv = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"rararl_jax.train" in argv and str(run).encode() in argv:
            return int(proc.name)
    return None


def _results(out: Path) -> dict:
    data = json.loads((out / "results.json").read_text())
    data.pop("meta", None)  # date, wall times, commit, command: not results
    return data


@pytest.mark.slow
def test_a_reproduction_as_local_jobs_agrees_with_the_inline_one_and_a_killed_job_resumes(tmp_path):
    """Seeds 0-3 as two local jobs of two seeds per config, one of them killed (SIGKILL, no save) after its
    first checkpoint: the resubmitted job resumes it, and results.json is the inline 4-seed sweep's."""
    from rararl_jax.cli import reproduce_main

    local = tmp_path / "local"
    proc = subprocess.Popen(
        [sys.executable, "-u", "-m", "rararl_jax.reproduce", "--scale", "smoke", "--seeds", "4", "--out", str(local),
         "--launcher", "local", "--seeds-per-job", "2", "--max-parallel", "2", *LONGER],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    victim = RunDir(local / "runs" / "bsdqn+seeds2-3")
    killed = None
    deadline = time.time() + 1500
    while proc.poll() is None and time.time() < deadline:
        if killed is None and victim.has_checkpoints() and not victim.is_complete():
            killed = _trainer_of(victim.path)
            if killed is not None:
                os.kill(killed, signal.SIGKILL)
        time.sleep(0.05)
    text = proc.communicate(timeout=60)[0]
    assert proc.returncode == 0, text
    assert killed is not None, "the job finished before it could be killed"
    assert "[bsdqn+seeds2-3] job" in text and "ended without finishing; resubmitting it once" in text, text
    book = json.loads((local / "jobs" / "jobs.json").read_text())
    assert len(book) == 7 * 2 + 1  # every training job and the evaluation, each a process of its own
    assert len({rec["job_id"] for rec in book.values()}) == len(book)
    resumed = Path(book["bsdqn+seeds2-3"]["stdout"]).read_text()
    assert f"resumed {victim.path} at chunk" in resumed

    inline = tmp_path / "inline"
    assert reproduce_main(["--scale", "smoke", "--seeds", "4", "--out", str(inline), *LONGER]) == 0
    assert _results(local) == _results(inline)
