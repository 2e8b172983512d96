"""The paper's pipeline in one command: train six configs, evaluate, write Table 1 and figures.

``python -m rararl_jax.reproduce --scale {smoke,cpu,paper} [--seeds S] [--out DIR]``
(the CLI is :func:`rararl_jax.cli.reproduce_main`)

1. trains ``dqn, bsdqn, bsdqnrand, bsdqnrandriskaverse, bsdqnadv,
   bsdqnadvriskaverse`` (seeds vmapped) into ``OUT/runs/NAME`` (a run that is
   already complete is reused, one with a checkpoint resumed: see
   :meth:`rararl_jax.rundir.RunDir.is_complete`);
2. evaluates every policy snapshot of every config under no, random and
   adversarial perturbation, the adversary being the final trained adversary
   of ``bsdqnadvriskaverse`` (seed 0), as the paper does;
3. writes ``table1.md``, ``table1.csv``, ``curves_{none,random,adversarial}.png``,
   ``td_credit.png``, ``filmstrip.png``, ``curves.jsonl`` and an ``index.md``
   that shows them and says claim by claim whether the paper's findings hold.

Optional extra passes over the same trained models, each into its own
sub-folder with the same files: ``--stress-every K`` (the trained adversary
acting after every K protagonist actions instead of 10: ``OUT/stress-K/``) and
``--wall-seeker`` (the scripted wall seeker as the adversary, after every 10:
``OUT/wall-seeker/``).
"""

from __future__ import annotations

import datetime as dt
import json
import os
import platform
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import numpy as np

from rararl_jax import build
from rararl_jax import evaluate as ev
from rararl_jax import figures, report
from rararl_jax.claims import summarize_claims
from rararl_jax._xla import enable_compilation_cache
from rararl_jax.config import CONFIG_NAMES, load_config
from rararl_jax.rundir import RunDir
from rararl_jax.runner import run

ADV_SOURCE = "bsdqnadvriskaverse"
ADV_CONFIGS = ("bsdqnadv", "bsdqnadvriskaverse")


def train_all(scale: str, seeds: int, out: Path, overrides: Sequence[str] = (),
              configs: Sequence[str] = CONFIG_NAMES, log: Callable[[str], None] = print) -> dict:
    """Train every config (skipping complete runs, resuming partial ones); wall seconds per config."""
    walls = {}
    for name in configs:
        run_dir = RunDir(out / "runs" / name)
        if run_dir.is_complete():
            log(f"[{name}] already trained in {run_dir.path}")
            continue
        t = time.perf_counter()
        partial = run_dir.has_checkpoints()
        config = None if partial else load_config(name, scale, overrides)
        result = run(config, run_dir.path, num_seeds=seeds, resume=partial, log=log)
        if not result.interrupted:
            figures.plot_run(run_dir.path)
        walls[name] = time.perf_counter() - t
    return walls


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


def write_report(out: Path, rows: list[dict], *, scale: str, seeds: int, xi: int,
                 runs: Path, adversary: Any, meta: dict, note: str = "",
                 perturb_every: int | None = None) -> Path:
    """Table 1, figures, claims and index.md for evaluated curve rows, into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    report.save_rows(rows, out / "curves.jsonl")
    report.write_table1(rows, out, scale=scale, seeds=seeds,
                        note=f"adversary: {ev.describe_adversary(adversary, ADV_SOURCE)}. {note}".strip())
    figs = {}
    for path in figures.plot_all_curves(rows, out, xi=xi):
        figs[Path(path).stem] = str(path)
    if not ev.is_scripted(adversary):  # a scripted adversary has no value function: no TD_A / TD_P
        td_rows = [r for r in rows if r["config"] in ADV_CONFIGS]
        td = figures.plot_td_credit(td_rows, out / "td_credit.png", xi=xi)
        if td:
            figs["td_credit"] = str(td)
    figs["filmstrip"] = filmstrip(runs / "bsdqn", adversary, out / "filmstrip.png",
                                  perturb_every=perturb_every)
    table = report.table1(rows)
    claims = summarize_claims(table)
    (out / "meta.json").write_text(json.dumps(meta, indent=2))
    return Path(report.write_index(out, table=table, claims=claims, figures=figs, meta=meta))


def reproduce(scale: str, seeds: int, out: str | Path, *, overrides: Sequence[str] = (),
              stress_every: int | None = None, wall_seeker: bool = False,
              log: Callable[[str], None] = print) -> Path:
    """Run the whole pipeline; returns the path of ``index.md``.

    With ``stress_every`` the same trained models are also evaluated with one
    perturbation after every ``stress_every`` protagonist actions (a denser
    attack than the paper's 10, clearly labelled) into ``OUT/stress-K/``; with
    ``wall_seeker`` also with the scripted wall seeker as the adversary (after
    every 10 actions) into ``OUT/wall-seeker/``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    enable_compilation_cache()  # evaluation programs are cached too
    t0 = time.perf_counter()
    walls = train_all(scale, seeds, out, overrides, log=log)
    train_s = time.perf_counter() - t0

    runs = out / "runs"
    adversary = ev.final_adversary(runs / ADV_SOURCE)
    xi = load_config(ADV_SOURCE, scale, overrides).schedule.xi
    machine = (f"{platform.machine()}, {os.cpu_count()} CPU cores, JAX {jax.__version__} "
               f"on {jax.devices()[0].platform}")
    passes = [(out, None, adversary, "")]
    if stress_every:
        passes.append((out / f"stress-{stress_every}", stress_every, adversary,
                       f"STRESS TEST: one perturbation after every {stress_every} protagonist "
                       "actions (the paper uses 10)."))
    if wall_seeker:
        passes.append((out / "wall-seeker", None, "wall_seeker",
                       "SCRIPTED ADVERSARY: the wall seeker (full steer toward the nearer wall) "
                       "instead of the trained adversary, after every 10 protagonist actions."))
    index = None
    for folder, every, attacker, note in passes:
        t_eval = time.perf_counter()
        rows = []
        for name in CONFIG_NAMES:
            rows += ev.evaluate_run(runs / name, attacker, perturb_every=every, log=log)
        meta = {
            "date": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": machine,
            "wall_time_s": round(time.perf_counter() - t0, 1),
            "scale": scale,
            "seeds": seeds,
            "notes": (f"{note} " if note else "") + f"training wall time {train_s:.0f}s"
                     + (": " + ", ".join(f"{k} {v:.0f}s" for k, v in walls.items()) if walls else
                        " (runs reused)") + f"; evaluation {time.perf_counter() - t_eval:.0f}s",
        }
        path = write_report(folder, rows, scale=scale, seeds=seeds, xi=xi, runs=runs,
                            adversary=attacker, meta=meta, note=note, perturb_every=every)
        log(f"wrote {path}")
        index = index or path
    return index


if __name__ == "__main__":  # ``python -m rararl_jax.reproduce``: the CLI lives in rararl_jax.cli
    from rararl_jax.cli import reproduce_main

    raise SystemExit(reproduce_main())
