"""The paper's pipeline in one command: train the six configs, evaluate them with power, write the report.

``python -m rararl_jax.reproduce --scale S [--seeds N] [--out DIR] [--stress-every K] [--cpu-devices D]``
(the CLI is :func:`rararl_jax.cli.reproduce_main`)

1. trains ``dqn, bsdqn, bsdqnrand, bsdqnrandriskaverse, bsdqnadv,
   bsdqnadvriskaverse`` and the reference ``advscripted`` (the scripted
   driver as protagonist, a learned adversary) into ``OUT/runs/NAME``, seeds
   vmapped. A run counts as done only when its final checkpoint and snapshot
   are complete (:meth:`rararl_jax.rundir.RunDir.is_complete`): a done run is
   reused, a partial one resumed from its last checkpoint;

   **More seeds** than ``OUT`` holds train only the new ones: with seeds
   0-4 in ``OUT/runs/NAME``, ``--seeds 8`` trains seeds 5-7 as one more run,
   ``OUT/runs/NAME+seeds5-7`` (one seed: ``NAME+seed5``), with exactly the keys
   they have in one 8-seed sweep (:func:`rararl_jax.sweep.seed_keys` folds the
   seed index into the config's seed), and reuses seeds 0-4 as they are. A
   partial extra run resumes like any other; all of a config's runs must hold
   its config, and together seeds 0, 1, ... without a gap. **Fewer seeds**
   than ``OUT`` holds is a :class:`~rararl_jax.rundir.RunError` (remove the
   extra runs, or ask for all of them): a reproduction never silently drops
   trained seeds. With ``--cpu-devices D`` the seeds a call *adds* must be a
   multiple of ``D`` (they train as one sharded sweep). Folder names count
   seed indices in the sweep, which are the seed numbers for the default
   ``seed: 0``;
2. evaluates every snapshot of every config, and the scripted limit driver
   as a fixed victim, on the same fixed episodes (:func:`rararl_jax.evaluate.start_keys`)
   under: no perturbation, random perturbation, the final trained adversary of
   ``bsdqnadvriskaverse`` (seed 0, the paper's ``adversarial``), and the two
   fixed attackers of every driver, the scripted ``wall_seeker`` and the final
   adversary of ``advscripted`` (seed 0). Each snapshot's rows are kept in
   ``OUT/eval/PASS/RUN/STEP.json`` (``RUN``: ``CONFIG``, or an extra-seed run's
   ``CONFIG+seeds5-7``), so a killed evaluation resumes at the snapshot it was
   on and seeds added later do not re-evaluate the finished ones;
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

import dataclasses
import datetime as dt
import json
import re
import shutil
from pathlib import Path
from typing import Any, Callable, Sequence

from rararl_jax import build
from rararl_jax import evaluate as ev
from rararl_jax import figures, filmstrip, names, paper_table, power, readings, report, results, risk_report
from rararl_jax._xla import enable_compilation_cache
from rararl_jax.claims import summarize_claims
from rararl_jax.config import ConfigError, load_config
from rararl_jax.provenance import WallClock, commit, machine, moved as _moved
from rararl_jax.rundir import RunDir, RunError
from rararl_jax.runner import run

ADV_SOURCE = "bsdqnadvriskaverse"  # whose final adversary is the paper's ``adversarial`` condition
ADV_CONFIGS = ("bsdqnadv", "bsdqnadvriskaverse")  # their TD credit is plotted
REFERENCE_ATTACKER = "advscripted"  # the reference run: scripted protagonist, learned adversary
STAND_IN = "bsdqnadv"  # whose adversary stands in for advscripted's until that config exists
_EXTRA = re.compile(r"^(?P<name>[^+]+)\+seeds?(?P<first>\d+)(?:-(?P<last>\d+))?$")  # NAME+seeds5-7, NAME+seed5


def reference_available(scale: str, overrides: Sequence[str] = ()) -> bool:
    """Whether the ``advscripted`` configuration exists (else its adversary is stood in for)."""
    try:
        load_config(REFERENCE_ATTACKER, scale, overrides)
    except ConfigError:
        return False
    return True


def extra_run_name(name: str, first: int, count: int) -> str:
    """The folder of config ``name``'s run of seeds ``first .. first + count - 1`` added to an existing sweep."""
    return f"{name}+seed{first}" if count == 1 else f"{name}+seeds{first}-{first + count - 1}"


@dataclasses.dataclass(frozen=True)
class SeedRun:
    """One run directory of a config's seeds in a reproduction: seed indices ``first .. first + count - 1``."""

    run: RunDir
    first: int
    count: int

    def text(self) -> str:
        return f"seed {self.first}" if self.count == 1 else f"seeds {self.first}-{self.first + self.count - 1}"


def _found(runs: Path, name: str) -> list[SeedRun]:
    """Every folder of config ``name`` in ``runs`` (``NAME``, then ``NAME+seeds..`` by first seed), run or not.

    Raises:
      RunError: an extra-seed folder's run.json does not hold the seeds its name says.
    """
    found = []
    base = RunDir(runs / name)
    if base.path.exists():
        info = base.info()
        count = int(info.get("num_seeds", len(base.seeds()) if base.is_run() else 0))
        found.append(SeedRun(base, int(info.get("first_seed", 0)), count))
    extras = []
    for path in runs.iterdir() if runs.is_dir() else ():
        m = _EXTRA.match(path.name)
        if m and m["name"] == name and path.is_dir():
            first = int(m["first"])
            part = SeedRun(RunDir(path), first, int(m["last"] or first) - first + 1)
            info = part.run.info()
            if info and (int(info.get("first_seed", 0)), int(info.get("num_seeds", 0))) != (first, part.count):
                raise RunError(f"{path} is named for {part.text()} of {name}, but its run.json holds "
                               f"{info.get('num_seeds')} seed(s) from index {info.get('first_seed', 0)}; "
                               "remove that run")
            extras.append(part)
    return found + sorted(extras, key=lambda p: p.first)


def seed_runs(runs: str | Path, name: str) -> list[RunDir]:
    """The run directories that hold config ``name``'s seeds in a reproduction's ``runs`` folder, by seed.

    ``runs/NAME`` (seeds 0..), then the runs that added seeds to it (``NAME+seeds5-7``, ...).
    """
    return [p.run for p in _found(Path(runs), name) if p.run.is_run()]


def plan_seeds(runs: Path, name: str, config: Any, seeds: int,
               cpu_devices: int | None = None) -> tuple[list[SeedRun], list[SeedRun]]:
    """The runs that give config ``name`` its first ``seeds`` seeds in ``runs``; nothing is written.

    Returns:
      ``(runs to have, folders to remove)``: the existing runs with a checkpoint, in seed
      order (complete: reused; partial: resumed), then a new one for the seeds they lack, if any;
      and the folders without any checkpoint (killed before their first: nothing to resume).

    Raises:
      RunError: a folder of ``name`` holds another config, the runs leave a gap in the seeds,
        or they hold more than ``seeds`` seeds.
      ConfigError: ``cpu_devices`` > 1 and the seeds to add are not a multiple of it.
    """
    found = _found(runs, name)
    for part in found:
        if part.run.is_run():
            _check_same(part.run, config)
    kept = [p for p in found if p.run.has_checkpoints()]
    stale = [p for p in found if not p.run.has_checkpoints()]
    held = 0
    for part in kept:
        if part.first != held:
            missing = f"seed {held}" if part.first == held + 1 else f"seeds {held}-{part.first - 1}"
            raise RunError(f"{part.run.path} holds {part.text()} of {name}, but {runs} holds no run of its "
                           f"{missing}; remove that run or restore the missing one")
        held += part.count
    if held > seeds:
        listed = ", ".join(str(p.run.path) for p in kept)
        raise RunError(f"{runs} holds {held} seeds of {name} ({listed}), more than the {seeds} of this "
                       f"reproduction; pass --seeds {held} (trained seeds are never dropped silently), or remove "
                       "the last of those runs and ask for the seeds that are left")
    new = seeds - held
    if new and cpu_devices is not None and cpu_devices > 1 and new % cpu_devices:
        if not held:
            raise ConfigError(f"--cpu-devices {cpu_devices} shards the seeds: --seeds must be a multiple of "
                              f"{cpu_devices} (got {seeds})")
        up = held + -(-new // cpu_devices) * cpu_devices
        raise ConfigError(f"--cpu-devices {cpu_devices} shards the seeds: the {new} seed(s) that --seeds {seeds} "
                          f"adds to the {held} of {name} in {runs} must be a multiple of {cpu_devices} "
                          f"(e.g. --seeds {up})")
    if new:
        path = runs / (name if not kept else extra_run_name(name, held, new))
        kept.append(SeedRun(RunDir(path), held, new))
    return kept, stale


def train_all(scale: str, seeds: int, out: Path, overrides: Sequence[str] = (),
              configs: Sequence[str] = names.CONFIG_ORDER, log: Callable[[str], None] = print,
              clock: WallClock | None = None, cpu_devices: int | None = None) -> bool:
    """Train every config's ``seeds`` seeds into ``out/runs``: complete runs reused, partial ones resumed.

    A config whose runs hold fewer seeds gets one more run of the missing ones
    (:func:`plan_seeds`; seed numbers continue). Every config is checked before
    anything trains.

    Returns:
      False when a run was interrupted (Ctrl-C: it saved a checkpoint and the
      reproduction stops there), else True.

    Raises:
      RunError, ConfigError: as :func:`plan_seeds`, before anything trains.
    """
    if seeds < 1:
        raise ConfigError(f"--seeds must be >= 1; got {seeds}")
    runs = out / "runs"
    wanted = {name: load_config(name, scale, overrides) for name in configs}
    plans = {name: plan_seeds(runs, name, wanted[name], seeds, cpu_devices) for name in configs}
    for name in configs:
        parts, stale = plans[name]
        for part in stale:  # killed before its first checkpoint: nothing to resume
            again = any(p.run.path == part.run.path for p in parts)
            log(f"[{name}] {part.run.path} has no complete checkpoint; "
                + ("training it from the start" if again else "removing it (nothing to resume)"))
            shutil.rmtree(part.run.path)
        for part in parts:
            run_dir = part.run
            if run_dir.is_complete():
                log(f"[{name}] already trained in {run_dir.path}")
                continue
            partial = run_dir.has_checkpoints()
            if clock is not None:
                clock.phase(f"train/{name}")

            def log_tick(line: str) -> None:
                log(line)
                if clock is not None:
                    clock.tick()

            result = run(None if partial else wanted[name], run_dir.path, num_seeds=part.count, resume=partial,
                         first_seed=part.first, log=log_tick)
            if result.interrupted:
                return False
            figures.plot_run(run_dir.path)
    return True


def _check_same(run_dir: RunDir, config: Any) -> None:
    """RunError unless the run in ``run_dir`` was started with ``config`` (no mixed reproduction)."""
    saved = run_dir.config()
    if saved != config:
        raise RunError(f"{run_dir.path} holds a {saved.name} run at scale {saved.scale}, not this reproduction's "
                       f"config {config.name} at scale {config.scale} (or another --set); use another --out "
                       "or remove that run")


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
    """Curve rows of every snapshot of the six configs (all their seed runs) and of the scripted reference,
    cached per run and snapshot (``cache/RUN/STEP.json``)."""
    rows = []
    extra = {k: v for k, v in perturbers.items() if k != "adversarial"}
    for name in names.CONFIG_ORDER:
        for run_dir in seed_runs(runs, name):  # NAME, then any runs that added seeds: rows carry their seeds
            rows += ev.evaluate_run(run_dir.path, perturbers["adversarial"], attackers=extra,
                                    perturb_every=perturb_every, cache=cache / run_dir.path.name, log=log,
                                    td_conditions=("adversarial",) if name in ADV_CONFIGS else ())
    config = RunDir(runs / names.CONFIG_ORDER[0]).config()
    rows += ev.evaluate_reference(config, perturbers["adversarial"], attackers=extra, perturb_every=perturb_every,
                                  cache=cache / f"{ev.REFERENCE_DRIVER}.json", log=log)
    return rows


def write_report(out: Path, rows: list[dict], *, xi: int, runs: Path, adversary: Any, meta: dict,
                 descriptions: dict[str, str], perturb_every: int | None = None) -> Path:
    """Both Table 1 forms, Table 1 beside the paper's, figures (Fig. 6 by :mod:`rararl_jax.filmstrip`'s rule),
    claims, the variance-risk analysis (:mod:`rararl_jax.risk`, main pass only), results.json, meta.json and
    index.md for curve rows, into ``out``."""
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
    strip = filmstrip.paper_filmstrip(runs / "bsdqn", adversary, out / "filmstrip.png", perturb_every=perturb_every)
    figs["filmstrip"] = strip["path"]
    claims = summarize_claims(learned)
    powered = power.powered_table(rows)
    pages = {"Table 1 beside the paper's": paper_table.write_paper_comparison(rows, out, powered=powered,
                                  note=f"Scale `{meta['scale']}`, {meta['seeds']} seeds; adversary: "
                                       f"{ev.describe_adversary(adversary, ADV_SOURCE)}.")}
    if perturb_every is None:  # the main pass: the paper's mechanism, tested on the same final snapshots
        pages["Does the ensemble's variance see the risk?"] = risk_report.write_risk_report(out, runs, runs_of=seed_runs)
        risk_runs = {n: [r.path for r in seed_runs(runs, n)] for n in readings.RISK_CONFIGS if seed_runs(runs, n)}
        both = readings.evaluate_readings(risk_runs, adversary, attackers={"wall_seeker": "wall_seeker"},
                                          cache=out / "eval" / "readings")
        pages["The risk configs under both test-time readings"] = readings.write_readings(out, both)
    film = {k: strip[k] for k in ("episode", "share", "crash_step", "rule", "caption")}
    (out / "meta.json").write_text(json.dumps({**meta, "filmstrip": film}, indent=2))
    results.write_results_json(out, powered=powered, claims=claims, meta=meta, descriptions=descriptions)
    return Path(results.write_index(out, table=report.table1(rows), claims=claims, figures=figs, meta=meta,
                                    powered=powered, descriptions=descriptions, pages=pages))


def reproduce(scale: str, seeds: int, out: str | Path, *, overrides: Sequence[str] = (),
              stress_every: int | None = None, log: Callable[[str], None] = print,
              cpu_devices: int | None = None) -> Path | None:
    """Run (or resume) the whole pipeline; returns the path of ``index.md`` (None if training was interrupted).

    With ``stress_every`` the same trained models are also evaluated with one
    perturbation after every ``stress_every`` protagonist actions (a denser
    attack than the paper's 10, clearly labelled) into ``OUT/stress-K/``.
    ``cpu_devices``: the ``--cpu-devices`` count the seeds are sharded over (the seeds
    a call adds must be a multiple of it).

    Raises:
      ConfigError: ``stress_every`` is not a positive number (checked before anything runs),
        or the seeds to add do not shard over ``cpu_devices``.
      RunError: ``out`` holds runs of another config, or more seeds than ``seeds`` (:func:`plan_seeds`).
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
    configs = names.CONFIG_ORDER + ((REFERENCE_ATTACKER,) if available else ())
    if not train_all(scale, seeds, out, overrides, configs, log=log, clock=clock, cpu_devices=cpu_devices):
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
            "network": build.describe_network(config.protagonist, config.env.obs_type),
            "overrides": list(overrides),
            "seeds": sum(len(r.seeds()) for r in seed_runs(runs, ADV_SOURCE)),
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


if __name__ == "__main__":  # ``python -m rararl_jax.reproduce``: the CLI is rararl_jax.reproduce_cli
    from rararl_jax.cliutil import exit_with
    from rararl_jax.reproduce_cli import main

    exit_with(main)
