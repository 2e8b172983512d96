"""The two test-time readings side by side: the same snapshots on the head mean alone and with the risk term.

The paper (Sec. IV-B) selects actions at test time on the head mean Q~ alone and calls the
risk term a "variance guided exploration term" of training (Sec. V-B): that is the default
(``eval.risk_term_at_test: false``). With ``true`` the protagonist acts on Q~ - lambda Var
(eq:computeq1) and a learned adversary on Q~ + lambda Var (eq:computeq2). :func:`evaluate_readings`
evaluates runs under both, on the same snapshots (the last ``window``), seeds and fixed episodes;
:func:`readings_markdown` writes one table of the catastrophe reward per episode under each reading
and the paired per-seed difference with its 95% Student-t interval. ``reproduce`` writes it for
the risk configs (``readings.md``), :mod:`rararl_jax.lambda_report` for every lambda of a sweep.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from rararl_jax import evaluate as ev
from rararl_jax import stats
from rararl_jax.mdtable import markdown_table

WINDOW = 3  # the last three evaluated snapshots, the reproduction's statistic
READINGS = {False: "head mean (paper)", True: "with the risk term"}
RISK_CONFIGS = ("bsdqnrandriskaverse", "bsdqnadvriskaverse")


def evaluate_readings(runs: Mapping[str, Sequence[str | Path]], adversary: Any, *,
                      attackers: Mapping[str, Any] | None = None, window: int = WINDOW,
                      cache: str | Path | None = None, log: Callable[[str], None] = print) -> list[dict]:
    """Rows of ``evaluate_run`` (plus ``label`` and ``reading``) of the last ``window`` snapshots of every run.

    Args:
      runs: ``{label: [run directory, ...]}`` (e.g. a config and its seed runs).
      adversary, attackers: the conditions, as for :func:`rararl_jax.evaluate.evaluate_run`.
      cache: a folder; each run's rows go to ``cache/{mean,term}/RUN/STEP.json``.
    """
    rows = []
    for label, dirs in runs.items():
        for run in map(Path, dirs):
            for reading in READINGS:
                sub = None if cache is None else Path(cache) / ("term" if reading else "mean") / run.name
                part = ev.evaluate_run(run, adversary, attackers=attackers, last=window, td_conditions=(),
                                       risk_term_at_test=reading, cache=sub, log=log)
                rows += [{**r, "label": label, "reading": reading} for r in part]
    return rows


def per_seed(rows: Sequence[Mapping[str, Any]], label: str, reading: bool, condition: str,
             key: str) -> dict[int, float]:
    """``{seed: mean of key over the window's snapshots}`` of one label, reading and condition (NaN: missing)."""
    vals: dict[int, list[float]] = {}
    for r in rows:
        if r["label"] == label and r["reading"] == reading and r["condition"] == condition:
            v = r.get(key)
            vals.setdefault(r["seed"], []).append(math.nan if v is None else float(v))
    return {s: float(np.mean(v)) for s, v in sorted(vals.items())}


def difference(rows: Sequence[Mapping[str, Any]], label: str, condition: str,
               key: str = "catastrophe") -> tuple[stats.Interval | None, stats.Interval | None, stats.Interval | None]:
    """``(head mean, with the term, paired difference term - mean)``, t-intervals over seeds."""
    a = per_seed(rows, label, False, condition, key)
    b = per_seed(rows, label, True, condition, key)
    iv = lambda d: stats.t_interval(list(d.values())) if d else None  # noqa: E731
    return iv(a), iv(b), stats.paired_t(b, a)


def _fmt(iv: stats.Interval | None, sign: bool = False) -> str:
    if iv is None:
        return "—"
    f = "+.2f" if sign else ".2f"
    if iv.n < 2:
        return format(iv.mean, f)
    return f"{format(iv.mean, f)} [{format(iv.lo, f)}, {format(iv.hi, f)}]"


def readings_markdown(rows: Sequence[Mapping[str, Any]], labels: Sequence[str] | None = None,
                      conditions: Sequence[str] | None = None, key: str = "catastrophe") -> list[str]:
    """One table: per label and condition, ``key`` under each reading and the paired difference
    (mean over seeds [95% t-interval]), with how many seeds are paired."""
    labels = list(dict.fromkeys(r["label"] for r in rows)) if labels is None else list(labels)
    conditions = list(dict.fromkeys(r["condition"] for r in rows)) if conditions is None else list(conditions)
    body = []
    for label in labels:
        for cond in conditions:
            mean, term, diff = difference(rows, label, cond, key)
            if mean is None and term is None:
                continue
            body.append([label, cond, _fmt(mean), _fmt(term), _fmt(diff, sign=True), "—" if diff is None else diff.n])
    return markdown_table(["run", "condition", f"{key}: {READINGS[False]}", f"{key}: {READINGS[True]}",
                           "difference (term − mean) [95% t]", "seeds"], body, "llrrrr")


def write_readings(out: str | Path, rows: Sequence[Mapping[str, Any]], *, note: str = "") -> Path:
    """``OUT/readings.md``: :func:`readings_markdown` with what it is."""
    path = Path(out) / "readings.md"
    lines = ["# The risk configs under both test-time readings", "",
             "The same snapshots (the last {w} evaluated, each seed's value their mean), seeds and fixed episodes, "
             "evaluated with the protagonist and the trained adversary acting on the head mean alone (the paper's "
             "Sec. IV-B reading, `eval.risk_term_at_test: false`, which every other table uses) and on the head mean "
             "with the training risk term (Q̄ − λ Var, Q̄ + λ Var; `true`). Catastrophe reward per episode, mean over "
             "seeds [95% Student-t interval]; the difference is paired by seed.".format(w=WINDOW), ""]
    if note:
        lines += [note, ""]
    path.write_text("\n".join(lines + readings_markdown(rows) + [""]))
    return path


__all__ = ["READINGS", "RISK_CONFIGS", "WINDOW", "difference", "evaluate_readings", "per_seed", "readings_markdown",
           "write_readings"]
