"""The paper's pipeline in one command: train the six configs, evaluate them with power, write the report.

``python -m rararl_jax.reproduce --scale S [--seeds N] [--out DIR] [--stress-every K]``
(the CLI is :func:`rararl_jax.cli.reproduce_main`)

1. trains ``dqn, bsdqn, bsdqnrand, bsdqnrandriskaverse, bsdqnadv,
   bsdqnadvriskaverse`` and the reference ``advscripted`` (the scripted
   driver as protagonist, a learned adversary) into ``OUT/runs/NAME``, seeds
   vmapped. A run counts as done only when its final checkpoint and snapshot
   are complete (:meth:`rararl_jax.rundir.RunDir.is_complete`): a done run is
   reused, a partial one resumed from its last checkpoint;
2. evaluates every snapshot of every config, and the scripted limit driver
   as a fixed victim, on the same fixed episodes (:func:`rararl_jax.evaluate.start_keys`)
   under: no perturbation, random perturbation, the final trained adversary of
   ``bsdqnadvriskaverse`` (seed 0, the paper's ``adversarial``), and the two
   fixed attackers of every driver, the scripted ``wall_seeker`` and the final
   adversary of ``advscripted`` (seed 0). Each snapshot's rows are kept in
   ``OUT/eval/PASS/CONFIG/STEP.json``, so a killed evaluation resumes at the
   snapshot it was on;
3. writes ``table1.md`` / ``.csv`` (the paper's form: best over snapshots),
   ``table_powered.md`` / ``.csv`` (final snapshot and last-three mean with 95%
   bootstrap intervals over seeds, crash shares, the paper's statistic beside
   them), ``curves_CONDITION.png``, ``td_credit.png``, ``filmstrip.png``,
   ``curves.jsonl``, ``results.json``, ``meta.json`` and an ``index.md`` with
   the claims (:mod:`rararl_jax.claims`), wall time, machine and commit.

``meta.json`` records ``seeds``, ``total_steps``, ``xi``, ``episodes``,
``max_steps`` and ``wall_time_s``: the seconds spent on this output folder
over every invocation, training included (``OUT/wall.json`` keeps the
running sums, so a killed and resumed reproduction still reports its whole cost).

Until the ``advscripted`` configuration exists, the adversary of ``bsdqnadv``
stands in for it; the tables and ``meta.json`` say so. ``--stress-every K``
adds a pass with one perturbation after every K protagonist actions instead
of 10, into ``OUT/stress-K/``.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import platform
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import numpy as np

from rararl_jax import build
from rararl_jax import evaluate as ev
from rararl_jax import figures, power, report, results
from rararl_jax._xla import enable_compilation_cache
from rararl_jax.claims import summarize_claims
from rararl_jax.config import ConfigError, load_config
from rararl_jax.rundir import RunDir, RunError
from rararl_jax.runner import run

ADV_SOURCE = "bsdqnadvriskaverse"  # whose final adversary is the paper's ``adversarial`` condition
ADV_CONFIGS = ("bsdqnadv", "bsdqnadvriskaverse")  # their TD credit is plotted
REFERENCE_ATTACKER = "advscripted"  # the reference run: scripted protagonist, learned adversary
STAND_IN = "bsdqnadv"  # whose adversary stands in for advscripted's until that config exists


class WallClock:
    """Seconds spent on one output folder per phase, summed over invocations (kept in a JSON file).

    ``phase(name)`` starts a phase (ending the previous one); ``tick()`` writes
    the running sums, so a kill loses at most the time since the last tick.
    """

    def __init__(self, path: Path):
        self.path = path
        self.spent: dict[str, float] = json.loads(path.read_text()) if path.exists() else {}
        self._phase: str | None = None
        self._since = self._base = 0.0

    def phase(self, name: str) -> None:
        self.tick()
        self._phase, self._since, self._base = name, time.perf_counter(), self.spent.get(name, 0.0)

    def tick(self) -> None:
        if self._phase is None:
            return
        self.spent[self._phase] = self._base + time.perf_counter() - self._since
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        tmp.write_text(json.dumps(self.spent, indent=1))
        os.replace(tmp, self.path)

    def total(self) -> float:
        self.tick()
        return sum(self.spent.values())

    def training(self) -> dict[str, float]:
        return {k.split("/", 1)[1]: v for k, v in self.spent.items() if k.startswith("train/")}


def reference_available(scale: str, overrides: Sequence[str] = ()) -> bool:
    """Whether the ``advscripted`` configuration exists (else its adversary is stood in for)."""
    try:
        load_config(REFERENCE_ATTACKER, scale, overrides)
    except ConfigError:
        return False
    return True


def train_all(scale: str, seeds: int, out: Path, overrides: Sequence[str] = (),
              configs: Sequence[str] = report.CONFIG_ORDER, log: Callable[[str], None] = print,
              clock: WallClock | None = None) -> bool:
    """Train every config into ``out/runs/NAME``: complete runs reused, partial ones resumed.

    Returns:
      False when a run was interrupted (Ctrl-C: it saved a checkpoint and the
      reproduction stops there), else True.
    """
    for name in configs:
        run_dir = RunDir(out / "runs" / name)
        wanted = load_config(name, scale, overrides)
        if run_dir.is_run():
            _check_same(run_dir, wanted, seeds)
        if run_dir.is_complete():
            log(f"[{name}] already trained in {run_dir.path}")
            continue
        partial = run_dir.has_checkpoints()
        if run_dir.path.exists() and not partial:  # killed before its first checkpoint: nothing to resume
            log(f"[{name}] {run_dir.path} has no complete checkpoint; training it from the start")
            shutil.rmtree(run_dir.path)
        config = None if partial else wanted
        if clock is not None:
            clock.phase(f"train/{name}")

        def log_tick(line: str) -> None:
            log(line)
            if clock is not None:
                clock.tick()

        result = run(config, run_dir.path, num_seeds=seeds, resume=partial, log=log_tick)
        if result.interrupted:
            return False
        figures.plot_run(run_dir.path)
    return True


def _check_same(run_dir: RunDir, config: Any, seeds: int) -> None:
    """RunError unless the run in ``run_dir`` was started with ``config`` and ``seeds`` (no mixed reproduction)."""
    saved, num = run_dir.config(), int(run_dir.info().get("num_seeds", len(run_dir.seeds())))
    if saved != config or num != seeds:
        raise RunError(f"{run_dir.path} holds a {saved.name} run at scale {saved.scale} with {num} seed(s), "
                       f"not the {seeds} seed(s) of this reproduction's config (scale {config.scale}); "
                       "use another --out or remove that run")


def attackers(runs: Path, available: bool) -> tuple[dict[str, Any], dict[str, str], list[str]]:
    """The conditions' perturbers, what each is (for the tables), and notes (a stand-in, if any).

    Returns:
      ``({condition: perturber}`` for ``adversarial``, ``wall_seeker`` and
      ``advscripted``, ``{condition: description}`` for all five, notes).
    """
    adversarial = ev.final_adversary(runs / ADV_SOURCE)
    notes = []
    if available:
        reference = ev.final_adversary(runs / REFERENCE_ATTACKER)
        ref_text = ("one action of the final adversary of `advscripted`, trained against the scripted "
                    "driver (seed 0), after every 10")
    else:
        reference = ev.final_adversary(runs / STAND_IN)
        ref_text = (f"STAND-IN for `advscripted` (that configuration does not exist yet): one action of the "
                    f"final adversary of `{STAND_IN}` (seed 0) after every 10; it was trained against a "
                    "learning protagonist, not the scripted driver")
        notes.append(ref_text)
    described = {
        "none": "no perturbation",
        "random": "one uniformly random action after every 10 protagonist actions",
        "adversarial": f"one action of the final trained adversary of `{ADV_SOURCE}` (seed 0) after every 10",
        "wall_seeker": "one action of the scripted wall seeker (full steer toward the nearer wall) after every 10",
        "advscripted": ref_text,
    }
    return ({"adversarial": adversarial, "wall_seeker": "wall_seeker", "advscripted": reference},
            described, notes)


def evaluate_all(runs: Path, perturbers: dict[str, Any], cache: Path, *, perturb_every: int | None = None,
                 log: Callable[[str], None] = print) -> list[dict]:
    """Curve rows of every snapshot of the six configs and of the scripted reference, cached per snapshot."""
    rows = []
    extra = {k: v for k, v in perturbers.items() if k != "adversarial"}
    for name in report.CONFIG_ORDER:
        rows += ev.evaluate_run(runs / name, perturbers["adversarial"], attackers=extra,
                                perturb_every=perturb_every, cache=cache / name, log=log,
                                td_conditions=("adversarial",) if name in ADV_CONFIGS else ())
    config = RunDir(runs / report.CONFIG_ORDER[0]).config()
    rows += ev.evaluate_reference(config, perturbers["adversarial"], attackers=extra, perturb_every=perturb_every,
                                  cache=cache / f"{ev.REFERENCE_DRIVER}.json", log=log)
    return rows


def filmstrip(protagonist_run: Path, adversary: Any, path: Path,
              steps: int = 120, perturb_every: int | None = None) -> str:
    """Fig. 6: one protagonist, top row with the adversary, bottom with random perturbation.

    ``adversary``: a trained adversary (:class:`~rararl_jax.evaluate.TrainedAgent`) or a
    scripted adversary's name. The protagonist is seed 0 of the run's last snapshot, with its lambda.
    """
    run_dir = RunDir(protagonist_run)
    config = run_dir.config()
    params = jax.tree.map(lambda x: np.asarray(x)[0], run_dir.load_snapshot()["protagonist"])
    lam = ev.run_hparams(run_dir, config)["protagonist"].risk_lambda[0]
    env = build.build_env(config, max_steps=steps)
    prot = ev.network_actor(config, "protagonist", params, lam)
    rows = []
    for pert in (ev.adversary_actor(adversary, env), ev.random_actor()):
        _, rec = ev.run_episodes(env, prot, pert, jax.random.key(ev.EVAL_SEED), num_episodes=1,
                                 max_steps=steps, record=True,
                                 perturb_every=perturb_every or config.eval.perturb_every)
        rows.append((np.asarray(rec.frames)[:, 0], np.asarray(rec.actors)[:, 0]))
    frames_top, frames_bottom = rows[0][0], rows[1][0]
    titles = [[f"t={t}" + (" A" if a == 1 else "") for t, a in enumerate(r[1])] for r in rows]
    top = adversary.replace("_", " ") if ev.is_scripted(adversary) else "trained adversary"
    return figures.save_filmstrip_figure(frames_top, frames_bottom, path, top_label=top,
                                        panel_titles=(titles[0], titles[1]))


def write_report(out: Path, rows: list[dict], *, xi: int, runs: Path, adversary: Any, meta: dict,
                 descriptions: dict[str, str], perturb_every: int | None = None) -> Path:
    """Both Table 1 forms, figures, claims, results.json, meta.json and index.md for curve rows, into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    report.save_rows(rows, out / "curves.jsonl")
    learned = [r for r in rows if r["config"] != ev.REFERENCE_DRIVER]
    report.write_table1(rows, out, scale=meta["scale"], seeds=meta["seeds"],
                        note=f"adversary: {ev.describe_adversary(adversary, ADV_SOURCE)}.")
    power.write_powered_table(rows, out, descriptions=descriptions)
    figs = {Path(p).stem: str(p) for p in figures.plot_all_curves(learned, out, xi=xi)}
    td = figures.plot_td_credit([r for r in rows if r["config"] in ADV_CONFIGS], out / "td_credit.png",
                                xi=xi, condition="adversarial")
    if td:
        figs["td_credit"] = str(td)
    figs["filmstrip"] = filmstrip(runs / "bsdqn", adversary, out / "filmstrip.png", perturb_every=perturb_every)
    claims = summarize_claims(learned)
    powered = power.powered_table(rows)
    (out / "meta.json").write_text(json.dumps(meta, indent=2))
    results.write_results_json(out, powered=powered, claims=claims, meta=meta, descriptions=descriptions)
    return Path(results.write_index(out, table=report.table1(rows), claims=claims, figures=figs, meta=meta,
                                    powered=powered, descriptions=descriptions))


def commit() -> str:
    """The package checkout's git commit (12 hex digits, ``+dirty`` with uncommitted changes), or "unknown"."""
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "-C", str(here), "rev-parse", "--short=12", "HEAD"], check=True,
                              capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                               check=True, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def _moved(started_at: str) -> list[str]:
    """A note when the checkout changed while the reproduction ran (``commit`` is the one it started from)."""
    now = commit()
    return [] if now == started_at else [f"the checkout moved to {now} while this reproduction ran"]


def machine() -> str:
    return (f"{platform.machine()}, {os.cpu_count()} CPU cores, JAX {jax.__version__} "
            f"on {jax.devices()[0].platform}")


def reproduce(scale: str, seeds: int, out: str | Path, *, overrides: Sequence[str] = (),
              stress_every: int | None = None, log: Callable[[str], None] = print) -> Path | None:
    """Run (or resume) the whole pipeline; returns the path of ``index.md`` (None if training was interrupted).

    With ``stress_every`` the same trained models are also evaluated with one
    perturbation after every ``stress_every`` protagonist actions (a denser
    attack than the paper's 10, clearly labelled) into ``OUT/stress-K/``.

    Raises:
      ConfigError: ``stress_every`` is not a positive number (checked before anything runs).
    """
    if stress_every is not None and stress_every < 1:
        raise ConfigError(f"--stress-every must be a positive number of protagonist actions; got {stress_every}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    started_at = commit()  # the code that runs; HEAD may move while a long reproduction runs
    enable_compilation_cache()  # evaluation programs are cached too
    clock = WallClock(out / "wall.json")
    clock.phase("setup")
    available = reference_available(scale, overrides)
    configs = report.CONFIG_ORDER + ((REFERENCE_ATTACKER,) if available else ())
    if not train_all(scale, seeds, out, overrides, configs, log=log, clock=clock):
        clock.tick()
        return None

    runs = out / "runs"
    perturbers, descriptions, notes = attackers(runs, available)
    source = RunDir(runs / ADV_SOURCE)
    config = source.config()
    passes = [(out, None, "main", "")]
    if stress_every:
        passes.append((out / f"stress-{stress_every}", stress_every, f"stress-{stress_every}",
                       f"STRESS TEST: one perturbation after every {stress_every} protagonist "
                       "actions (the paper uses 10)."))
    index = None
    for folder, every, name, note in passes:
        def log_tick(line: str) -> None:
            log(line)
            clock.tick()

        clock.phase(f"evaluate/{name}")
        rows = evaluate_all(runs, perturbers, out / "eval" / name, perturb_every=every, log=log_tick)
        clock.phase("report")
        desc = descriptions if every is None else {k: v.replace("after every 10", f"after every {every}")
                                                    for k, v in descriptions.items()}
        meta = {
            "date": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": machine(),
            "commit": started_at,
            "scale": scale,
            "seeds": len(source.seeds(config)),
            "total_steps": config.train.total_steps,
            "xi": config.schedule.xi,
            "episodes": rows[0]["episodes"],
            "max_steps": config.eval.max_steps,
            "perturb_every": every or config.eval.perturb_every,
            "wall_time_s": round(clock.total(), 1),
            "train_wall_s": {k: round(v, 1) for k, v in clock.training().items()},
            "eval_wall_s": round(clock.spent.get(f"evaluate/{name}", 0.0), 1),
            "reference_attacker": REFERENCE_ATTACKER if available else f"stand-in: {STAND_IN}",
            "notes": [n for n in [note] + notes + _moved(started_at) if n],
        }
        path = write_report(folder, rows, xi=config.schedule.xi, runs=runs, adversary=perturbers["adversarial"],
                            meta=meta, descriptions=desc, perturb_every=every)
        clock.tick()
        log(f"wrote {path}")
        index = index or path
    return index


if __name__ == "__main__":  # ``python -m rararl_jax.reproduce``: the CLI lives in rararl_jax.cli
    from rararl_jax.cli import exit_with, reproduce_main

    exit_with(reproduce_main)
