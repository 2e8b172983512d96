"""Training runs as cluster jobs through submitit: Slurm, or local processes that behave the same.

The launcher sits above :mod:`rararl_jax.reproduce` and the trainer; nothing in the
core imports it (``tests/test_cli_layering.py`` checks that importing the core loads
neither submitit nor wandb). It needs the cluster extra: ``pip install 'rararl_jax[cluster]'``.

* :func:`submit_train` submits one ``python -m rararl_jax.train`` as a job (``train --launcher``).
* :func:`reproduce_jobs` is ``reproduce --launcher local|slurm``: every training run of the
  reproduction, one config x one block of ``--seeds-per-job`` seeds (``runs/NAME``,
  ``runs/NAME+seeds2-3``, ..., the folders ``reproduce --seeds`` writes), is one job; when
  all are trained, one more job runs ``reproduce`` itself, which finds every run trained,
  evaluates them and writes the report with the same code as ``--launcher inline``.

A job is a :class:`Command`: it runs the command line in a child process whose output is
the job's log, so that the trainer's own signal handling applies (SIGTERM: finish the
chunk, save, exit 143). On a Slurm preemption or time limit, submitit signals the job
(USR2) and calls :meth:`Command.checkpoint`, which sends the child SIGTERM, waits for its
checkpoint and returns the same command for the requeue; the requeued job resumes the run
(``--or-resume``). Job ids are kept in ``JOBS/jobs.json``, so running the same command again
re-attaches: trained runs are reused, running jobs waited for, and a job that ended without
finishing its run (killed, failed, stopped) is resubmitted once, its log's tail printed; a
job that fails twice in one invocation stops it with one ``error:`` line naming the job and
its log. Everything a finished job wrote stays.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from rararl_jax.config import ConfigError
from rararl_jax.rundir import RunDir, RunError

LAUNCHER_FLAGS = {"--launcher": 1, "--jobs-dir": 1, "--slurm-partition": 1, "--slurm-gpus-per-job": 1,
                  "--slurm-time": 1, "--slurm-opt": 1, "--seeds-per-job": 1, "--max-parallel": 1}
"""Command-line flags of the launcher (with their number of values), dropped from a job's own command."""
DEFAULT_TIME_MIN = 240
LOG_TAIL = 15


@dataclasses.dataclass(frozen=True)
class Options:
    """Where jobs run: ``launcher`` local or slurm, and the Slurm options of :func:`executor`."""

    launcher: str = "local"
    partition: str | None = None
    gpus_per_job: int | None = None
    time_min: int | None = None
    slurm_opts: tuple[str, ...] = ()


def options_from_args(args: Any) -> Options:
    return Options(args.launcher, args.slurm_partition, args.slurm_gpus_per_job, args.slurm_time,
                   tuple(args.slurm_opts))


def _value(text: str) -> Any:
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def slurm_parameters(options: Options, name: str) -> dict[str, Any]:
    """submitit's ``AutoExecutor.update_parameters`` keywords for one job of ``options``.

    ``--slurm-opt k=v`` becomes submitit's ``slurm_k`` where SlurmExecutor knows ``k``
    (account, qos, constraint, mem, exclude, ...), a generic parameter where it is one
    (``mem_gb``, ``cpus_per_task``), else an sbatch option in ``slurm_additional_parameters``.
    """
    from submitit.slurm.slurm import SlurmExecutor

    known = SlurmExecutor._valid_parameters()
    generic = {"mem_gb", "cpus_per_task", "nodes", "tasks_per_node", "gpus_per_node", "timeout_min", "name"}
    params: dict[str, Any] = {"name": name, "nodes": 1, "tasks_per_node": 1,
                              "gpus_per_node": 1 if options.gpus_per_job is None else options.gpus_per_job,
                              "timeout_min": options.time_min or DEFAULT_TIME_MIN}
    if options.partition:
        params["slurm_partition"] = options.partition
    extra: dict[str, Any] = {}
    for text in options.slurm_opts:
        key, sep, value = text.partition("=")
        key = key.strip().lstrip("-").replace("-", "_")
        if not sep or not key:
            raise ConfigError(f"--slurm-opt takes KEY=VALUE; got {text!r}")
        if key in generic:
            params[key] = _value(value)
        elif key in known:
            params[f"slurm_{key}"] = _value(value)
        else:
            extra[key.replace("_", "-")] = value
    if extra:
        params["slurm_additional_parameters"] = extra
    return params


def executor(options: Options, folder: Path, name: str) -> Any:
    """A submitit executor for one job: ``LocalExecutor`` (local) or ``AutoExecutor(cluster="slurm")``."""
    try:
        import submitit
    except ImportError as err:
        raise ConfigError(f"--launcher {options.launcher} needs submitit: pip install 'rararl_jax[cluster]'") from err
    folder = Path(folder) / "%j"
    if options.launcher == "local":
        ex = submitit.LocalExecutor(folder=folder)
        ex.update_parameters(timeout_min=options.time_min or 7 * 24 * 60)
        return ex
    if options.launcher != "slurm":
        raise ConfigError(f"unknown launcher {options.launcher!r}; allowed: local, slurm")
    try:
        ex = submitit.AutoExecutor(folder=folder, cluster="slurm")
    except RuntimeError as err:  # no srun here
        raise ConfigError(f"--launcher slurm: {err}") from None
    ex.update_parameters(**slurm_parameters(options, name))
    return ex


def _die_with_parent() -> None:  # pragma: no cover (runs in the child between fork and exec)
    """The child gets SIGTERM when the job process dies: it saves and stops instead of training on, orphaned."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


@dataclasses.dataclass
class Command:
    """What a job runs: ``python -m MODULE ARGV`` in a child process (stdout and stderr: the job's log).

    Calling it returns the child's exit status 0, or raises RuntimeError naming another status
    (the job then counts as failed). :meth:`checkpoint` is submitit's checkpointing hook.
    """

    module: str
    argv: list[str]
    label: str = ""

    def __post_init__(self) -> None:
        self._proc: subprocess.Popen | None = None

    def command(self) -> list[str]:
        return [sys.executable, "-u", "-m", self.module, *self.argv]

    def __call__(self) -> int:
        sys.stdout.flush()
        alone = os.name == "posix" and threading.active_count() == 1  # preexec_fn is unsafe beside other threads
        self._proc = subprocess.Popen(self.command(), preexec_fn=_die_with_parent if alone else None)
        while self._proc.poll() is None:  # not wait(): checkpoint() may run in between, in a signal handler
            time.sleep(0.5)
        rc = self._proc.returncode
        if rc != 0:
            raise RuntimeError(f"{' '.join(self.command()[1:])} exited with status {rc}")
        return rc

    def checkpoint(self, *args: Any, **kwargs: Any) -> Any:
        """Preempted or at its time limit: SIGTERM to the child (it finishes the chunk and saves), then the
        same command again, for submitit to requeue (it resumes the run)."""
        from submitit.helpers import DelayedSubmission

        from rararl_jax.signals import grace_seconds

        proc = self._proc
        if proc is not None and proc.returncode is None:
            proc.send_signal(signal.SIGTERM)
            deadline = time.time() + grace_seconds() + 10
            while time.time() < deadline and os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) \
                    is None:  # WNOWAIT: leaves the child for the interrupted poll() to reap
                time.sleep(0.2)
        return DelayedSubmission(Command(self.module, list(self.argv), self.label))

    def __getstate__(self) -> dict[str, Any]:
        return {"module": self.module, "argv": self.argv, "label": self.label}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._proc = None


def strip_launcher(argv: Sequence[str]) -> list[str]:
    """``argv`` without the launcher's flags (:data:`LAUNCHER_FLAGS`), in both ``--flag v`` and ``--flag=v`` forms."""
    out, skip = [], 0
    for arg in argv:
        if skip:
            skip -= 1
            continue
        name = arg.split("=", 1)[0]
        if name in LAUNCHER_FLAGS:
            skip = 0 if "=" in arg else LAUNCHER_FLAGS[name]
            continue
        out.append(arg)
    return out


def train_argv(argv: Sequence[str], out: str | Path) -> list[str]:
    """A train job's arguments: the user's, less the launcher's and ``--out``, then ``--out`` absolute and
    ``--or-resume`` (a requeued or resubmitted job resumes its run)."""
    args = strip_launcher(argv)
    drop = {i for i, a in enumerate(args) if a == "--out"}
    kept = [a for i, a in enumerate(args) if i not in drop and i - 1 not in drop and not a.startswith("--out=")]
    return kept + ["--out", str(Path(out).resolve()), "--or-resume"]


def submit(options: Options, jobs_dir: Path, name: str, command: Command) -> Any:
    return executor(options, jobs_dir, f"rararl-{name}").submit(command)


def submit_train(argv: Sequence[str], out: str | Path, options: Options, jobs_dir: str | Path | None = None) -> Any:
    """``train --launcher``: one job training the run ``out`` (:func:`train_argv`); the submitit job."""
    jobs = Path(jobs_dir) if jobs_dir else Path(out).resolve().parent / "jobs"
    return submit(options, jobs, Path(out).name, Command("rararl_jax.train", list(argv), Path(out).name))


@dataclasses.dataclass(frozen=True)
class Block:
    """One training job of a reproduction: config ``name``'s seed indices ``first .. first + count - 1``."""

    name: str
    first: int
    count: int
    run: RunDir

    @property
    def label(self) -> str:
        return self.run.path.name


def plan_blocks(runs: Path, name: str, config: Any, seeds: int, per_job: int) -> list[Block]:
    """The runs that give config ``name`` seeds ``0 .. seeds-1`` in ``runs``: its runs there (trained or
    not, with their seeds), and new blocks of at most ``per_job`` seeds for the seeds they lack.

    Raises:
      RunError: a run of ``name`` there holds another config, or seeds beyond ``seeds``.
    """
    from rararl_jax.reproduce import extra_run_name, seed_runs

    held = {}
    for run in seed_runs(runs, name):
        info = run.info()
        if run.config() != config:
            raise RunError(f"{run.path} holds a {run.config().name} run at scale {run.config().scale} that is not "
                           f"this reproduction's config {name} (or another --set); use another --out or remove it")
        first, count = int(info.get("first_seed", 0)), int(info.get("num_seeds", 1))
        if first + count > seeds:
            raise RunError(f"{runs} holds seeds up to {first + count - 1} of {name} ({run.path}), more than the "
                           f"{seeds} of this reproduction; pass --seeds {first + count} or remove that run")
        held[first] = Block(name, first, count, run)
    blocks, s = [], 0
    starts = sorted(held)
    while s < seeds:
        if s in held:
            blocks.append(held[s])
            s += held[s].count
            continue
        nxt = min([f for f in starts if f > s] + [seeds, s + per_job])
        path = runs / (name if s == 0 else extra_run_name(name, s, nxt - s))
        blocks.append(Block(name, s, nxt - s, RunDir(path)))
        s = nxt
    return blocks


class JobBook:
    """``JOBS/jobs.json``: the submitit job of each training run (and of the evaluation), for re-attaching."""

    def __init__(self, folder: Path, options: Options):
        self.folder, self.options = folder, options
        self.path = folder / "jobs.json"
        self.jobs: dict[str, dict[str, Any]] = json.loads(self.path.read_text()) if self.path.exists() else {}

    def record(self, label: str, job: Any) -> None:
        self.jobs[label] = {"job_id": str(job.job_id), "launcher": self.options.launcher,
                            "stdout": str(job.paths.stdout), "stderr": str(job.paths.stderr)}
        self.folder.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(".jobs.json.tmp")
        tmp.write_text(json.dumps(self.jobs, indent=1))
        os.replace(tmp, self.path)

    def attach(self, label: str) -> Any | None:
        """The recorded job of ``label`` if it is still pending or running, else None."""
        rec = self.jobs.get(label)
        if rec is None or rec["launcher"] != self.options.launcher:
            return None
        import submitit

        if rec["launcher"] == "local":
            pid = int(rec["job_id"])
            try:
                alive = "submitit" in Path(f"/proc/{pid}/cmdline").read_text()
            except OSError:
                alive = False
            return _Detached(pid, rec) if alive else None
        job = submitit.SlurmJob(folder=self.folder / "%j", job_id=rec["job_id"])
        return None if job.done() else job


class _Detached:
    """A local job started by an earlier invocation (its controller's pid): done when the pid is gone."""

    def __init__(self, pid: int, rec: dict[str, Any]):
        self.job_id, self.rec = str(pid), rec

    def done(self) -> bool:
        return not Path(f"/proc/{self.job_id}").exists()


def _log_of(book: JobBook, label: str) -> Path | None:
    return Path(book.jobs[label]["stderr"]) if label in book.jobs else None


def _tail(path: Path | None, lines: int = LOG_TAIL) -> str:
    if path is None:
        return "  (no log)"
    texts = []
    for p in (path.with_suffix(".out"), path):
        if p.exists():
            texts += [f"  {line}" for line in p.read_text(errors="replace").splitlines()[-lines:]]
    return "\n".join(texts) or f"  ({path} is empty)"


def run_jobs(tasks: Sequence[tuple[str, Command, Callable[[], bool]]], book: JobBook, *, max_parallel: int | None,
             log: Callable[[str], None] = print, poll_s: float = 2.0) -> None:
    """Run every ``(label, command, done)`` task as a job until ``done()``: re-attached to a recorded job still
    running, else submitted (at most ``max_parallel`` at once); a job that ends before ``done()`` is
    resubmitted once with its log's tail printed (a job of an earlier invocation that ended so too).

    Raises:
      RunError: a job ended twice without ``done()``: the job and its log, in one line.
    """
    failures = {label: 0 for label, _, _ in tasks}
    waiting = []
    for task in tasks:
        if task[2]():
            log(f"[{task[0]}] already done")
        else:
            waiting.append(task)
    running: dict[str, Any] = {}
    for label, _, _ in list(waiting):
        job = book.attach(label)
        if job is not None:
            log(f"[{label}] re-attached to job {job.job_id}")
            running[label] = job
        elif label in book.jobs:
            failures[label] = 1
            log(f"[{label}] job {book.jobs[label]['job_id']} ended without finishing; resubmitting it once. "
                f"Its log ({_log_of(book, label)}) ends:\n{_tail(_log_of(book, label))}")
    commands = {label: (cmd, done) for label, cmd, done in waiting}
    queue = [label for label, _, _ in waiting if label not in running]
    while queue or running:
        while queue and (max_parallel is None or len(running) < max_parallel):
            label = queue.pop(0)
            job = submit(book.options, book.folder, label, commands[label][0])
            book.record(label, job)
            running[label] = job
            log(f"[{label}] submitted job {job.job_id} ({book.options.launcher}); log {job.paths.stdout}")
        time.sleep(poll_s)
        for label, job in list(running.items()):
            if not job.done():
                continue
            del running[label]
            if commands[label][1]():
                log(f"[{label}] job {job.job_id} done")
                continue
            failures[label] += 1
            where = _log_of(book, label)
            if failures[label] >= 2:
                raise RunError(f"job {job.job_id} ({label}) failed twice; its log: {where}")
            log(f"[{label}] job {job.job_id} ended without finishing; resubmitting it once. Its log ({where}) "
                f"ends:\n{_tail(where)}")
            queue.append(label)


def _flags(pairs: Sequence[tuple[str, Any]]) -> list[str]:
    return [x for flag, value in pairs if value is not None for x in (flag, str(value))]


def reproduce_jobs(scale: str, seeds: int, out: str | Path, *, options: Options, overrides: Sequence[str] = (),
                   stress_every: int | None = None, cpu_devices: int | None = None, seeds_per_job: int | None = None,
                   max_parallel: int | None = None, jobs_dir: str | Path | None = None,
                   wandb: tuple[str, str | None] | None = None, log: Callable[[str], None] = print) -> Path:
    """``reproduce --launcher local|slurm``: the training runs as jobs (:func:`plan_blocks`, :func:`run_jobs`),
    then one job of ``reproduce`` itself for the evaluation and the report; the path of ``index.md``.

    Args:
      seeds_per_job: seeds of one config per training job (default: all ``seeds`` in one).
      max_parallel: jobs running at once (default: 1 with ``local``, unlimited with ``slurm``).
      jobs_dir: submitit's folder (default ``OUT/jobs``).
      wandb: ``(project, mode)`` to log to Weights & Biases, one run per seed, grouped by reproduction.

    Raises:
      ConfigError, RunError: bad options, a run of another config in ``OUT``, a job that failed twice.
    """
    from rararl_jax import report
    from rararl_jax import reproduce as rp
    from rararl_jax.config import load_config

    per_job = seeds if seeds_per_job is None else seeds_per_job
    if seeds < 1 or per_job < 1:
        raise ConfigError(f"--seeds and --seeds-per-job must be >= 1; got {seeds} and {per_job}")
    if cpu_devices and cpu_devices > 1 and (per_job % cpu_devices or seeds % per_job % cpu_devices):
        raise ConfigError(f"--cpu-devices {cpu_devices} shards each job's seeds: --seeds-per-job (and the last "
                          f"block of --seeds) must be a multiple of {cpu_devices}")
    if stress_every is not None and stress_every < 1:
        raise ConfigError(f"--stress-every must be a positive number of protagonist actions; got {stress_every}")
    out = Path(out).resolve()
    runs = out / "runs"
    book = JobBook(Path(jobs_dir).resolve() if jobs_dir else out / "jobs", options)
    if max_parallel is None and options.launcher == "local":
        max_parallel = 1
    sets = [x for text in overrides for x in ("--set", text)]
    common = _flags([("--cpu-devices", cpu_devices)])
    if wandb is not None:
        from rararl_jax.tracking import reproduction_group

        common += _flags([("--wandb", wandb[0]), ("--wandb-mode", wandb[1]), ("--wandb-group", reproduction_group(out))])
    configs = report.CONFIG_ORDER + ((rp.REFERENCE_ATTACKER,) if rp.reference_available(scale, overrides) else ())
    tasks = []
    for name in configs:
        for b in plan_blocks(runs, name, load_config(name, scale, overrides), seeds, per_job):
            argv = ["--config", name, "--scale", scale, *sets, "--seeds", str(b.count),
                    "--first-seed-index", str(b.first), "--out", str(b.run.path), "--or-resume", *common]
            tasks.append((b.label, Command("rararl_jax.train", argv, b.label), b.run.is_complete))
    log(f"reproduce: {len(tasks)} training job(s) of {len(configs)} configs x {seeds} seeds "
        f"(at most {per_job} per job), {options.launcher} launcher; jobs in {book.folder}")
    run_jobs(tasks, book, max_parallel=max_parallel, log=log)
    index, since = out / "index.md", time.time()
    argv = ["--scale", scale, "--seeds", str(seeds), "--out", str(out), *sets,
            *_flags([("--stress-every", stress_every)]), *common]
    run_jobs([("evaluate+report", Command("rararl_jax.reproduce", argv, "evaluate+report"),
               lambda: index.exists() and index.stat().st_mtime >= since)], book, max_parallel=None, log=log)
    return index


__all__ = ["Block", "Command", "JobBook", "Options", "executor", "options_from_args", "plan_blocks",
           "reproduce_jobs", "run_jobs", "slurm_parameters", "strip_launcher", "submit_train", "train_argv"]
