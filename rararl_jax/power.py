"""The powered Table 1: final and last-three snapshots with bootstrap intervals over seeds, crash shares.

The paper's Table 1 (:func:`rararl_jax.report.table1`) takes the best
snapshot of each configuration, which favours whoever has the noisiest curve.
The powered table reports, per configuration and test condition, the final
snapshot and the mean of the last three, each as the seed mean with its 95%
bootstrap interval over seeds (:mod:`rararl_jax.stats`), the share of
episodes with a catastrophe step, the final total progress, and the paper's
"best over snapshots" beside them, labelled. Pure NumPy, from curve rows
(see :mod:`rararl_jax.rows`).
"""

from __future__ import annotations

import csv
import math
import os
from typing import Any, Iterable, Mapping

import numpy as np

from rararl_jax import stats
from rararl_jax.mdtable import markdown_table
from rararl_jax.names import CONDITION_LABELS, ordered_conditions, ordered_configs, row_label
from rararl_jax.report import table1, table_conditions
from rararl_jax.rows import is_finite, seed_values, window_values

WINDOW = 3  # "the last three snapshots"


def powered_table(rows: Iterable[Mapping[str, Any]], window: int = WINDOW,
                  level: float = stats.LEVEL) -> dict[str, dict[str, dict[str, Any]]]:
    """The powered Table 1: final snapshot and last-``window`` mean, with bootstrap intervals over seeds.

    For each (config, condition), with the config's snapshot steps sorted:

    * ``final``: :class:`~rararl_jax.stats.Interval` of the per-seed
      catastrophe reward at the last step (mean over seeds, ``level`` bootstrap
      interval over seeds); ``last``: the same for each seed's mean over the
      last ``window`` steps;
    * ``crash_final`` / ``crash_last``: the share of episodes with a
      catastrophe step at the last step / over the last ``window`` steps
      (NaN where rows carry no ``crashed``);
    * ``progress_final``: the Interval of the total progress per episode at the last step;
    * ``best``, ``best_std``, ``best_step``: the paper's "best over snapshots" (:func:`table1`);
    * ``final_step``, ``last_steps``, ``seeds``.

    Returns:
      ``table[config][condition]`` as above, in :func:`ordered_configs` /
      :func:`ordered_conditions` order.
    """
    rows = list(rows)
    best = table1(rows)
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for cond in ordered_conditions(r["condition"] for r in rows):
        steps = {cfg: sorted(by_step) for cfg, by_step in seed_values(rows, "catastrophe", cond).items()}
        final, last = window_values(rows, "catastrophe", cond, 1), window_values(rows, "catastrophe", cond, window)
        crash_f, crash_l = window_values(rows, "crashed", cond, 1), window_values(rows, "crashed", cond, window)
        progress = window_values(rows, "total_progress", cond, 1)
        for cfg in steps:
            b = best[cfg][cond]
            out.setdefault(cfg, {})[cond] = {
                "final": stats.bootstrap_interval(list(final[cfg].values()), level),
                "last": stats.bootstrap_interval(list(last[cfg].values()), level),
                "crash_final": float(np.mean(list(crash_f[cfg].values()))) if cfg in crash_f else math.nan,
                "crash_last": float(np.mean(list(crash_l[cfg].values()))) if cfg in crash_l else math.nan,
                "progress_final": stats.bootstrap_interval(list(progress[cfg].values()), level)
                if cfg in progress else None,
                "best": b["best"], "best_std": b["std"], "best_step": b["step"],
                "final_step": steps[cfg][-1], "last_steps": steps[cfg][-window:], "seeds": len(final[cfg]),
            }
    return {cfg: out[cfg] for cfg in ordered_configs(out)}


def fmt_interval(iv: stats.Interval | None, digits: int = 2) -> str:
    """``mean [lo, hi]``; a single seed's value alone (no interval)."""
    if iv is None:
        return "—"
    if iv.n < 2:
        return f"{iv.mean:.{digits}f}"
    return f"{iv.mean:.{digits}f} [{iv.lo:.{digits}f}, {iv.hi:.{digits}f}]"


def _fmt_share(x: float) -> str:
    return "—" if not is_finite(x) else f"{100 * x:.0f}%"


POWERED_CAPTION = (
    "Catastrophe reward per episode (higher is better; r_cat = -2.5 per step with damage or stuck): "
    "the seed mean with its 95% bootstrap interval over seeds [lo, hi], at the **final** snapshot and "
    "averaged over the **last {window}** snapshots; **crashed**: the share of episodes with at least one "
    "catastrophe step; **paper**: the paper's Table 1 statistic, the best snapshot's seed mean ± std "
    "across seeds (max over snapshots: optimistic, shown for comparison only). The scripted driver is a "
    "fixed, deterministic reference on the same episodes: one value, no interval."
)


def powered_overview_markdown(table: Mapping[str, Mapping[str, Mapping[str, Any]]], key: str = "last") -> str:
    """A configs x conditions matrix of one powered statistic: ``mean [lo, hi] · crashed share``.

    ``key``: ``"last"`` (mean of the last snapshots) or ``"final"``.
    """
    conditions = table_conditions(table)
    body = []
    for cfg, by_cond in table.items():
        cells = [row_label(cfg)]
        for cond in conditions:
            e = by_cond.get(cond)
            cells.append("—" if e is None else
                         f"{fmt_interval(e[key])} · {_fmt_share(e['crash_' + key])}")
        body.append(cells)
    return "\n".join(markdown_table(["Exp"] + [CONDITION_LABELS.get(c, c) for c in conditions], body)) + "\n"


def powered_markdown(table: Mapping[str, Mapping[str, Mapping[str, Any]]], *, window: int = WINDOW,
                     descriptions: Mapping[str, str] | None = None, caption: str = "") -> str:
    """The powered table as markdown: one sub-table per condition, rows = configs then the reference.

    Args:
      table: output of :func:`powered_table`.
      window: the window it was computed with (for the headers).
      descriptions: condition -> what its perturber is (printed under its heading).
      caption: text above the tables (default :data:`POWERED_CAPTION`).
    """
    lines = [caption or POWERED_CAPTION.format(window=window), ""]
    for cond in table_conditions(table):
        if not any(cond in by_cond for by_cond in table.values()):
            continue
        lines += [f"### {CONDITION_LABELS.get(cond, cond)}", ""]
        if descriptions and cond in descriptions:
            lines += [descriptions[cond], ""]
        head = ["Exp", "final [95% CI]", "crashed", f"last {window} [95% CI]", "crashed", "total progress, final",
                "paper: best (step)", "seeds", "final step"]
        body = []
        for cfg, by_cond in table.items():
            e = by_cond.get(cond)
            if e is not None:
                body.append([row_label(cfg), fmt_interval(e["final"]), _fmt_share(e["crash_final"]),
                             fmt_interval(e["last"]), _fmt_share(e["crash_last"]),
                             fmt_interval(e["progress_final"], 0),
                             f"{e['best']:.2f} ± {e['best_std']:.2f} ({e['best_step']:,})", e["seeds"],
                             f"{e['final_step']:,}"])
        lines += markdown_table(head, body) + [""]
    return "\n".join(lines)


POWERED_CSV_COLUMNS = (
    "config", "condition", "final", "final_lo", "final_hi", "crash_final", "last", "last_lo", "last_hi",
    "crash_last", "progress_final", "progress_final_lo", "progress_final_hi", "best", "best_std",
    "best_step", "seeds", "final_step", "last_steps",
)


def powered_csv_rows(table: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> list[dict[str, Any]]:
    """The powered table flattened to one dict per (config, condition), keys ``POWERED_CSV_COLUMNS``."""
    out = []
    for cfg, by_cond in table.items():
        for cond, e in by_cond.items():
            r: dict[str, Any] = {"config": cfg, "condition": cond}
            for k in ("final", "last", "progress_final"):
                iv = e[k] or stats.Interval(math.nan, math.nan, math.nan, 0)
                r.update({k: iv.mean, f"{k}_lo": iv.lo, f"{k}_hi": iv.hi})
            r.update(crash_final=e["crash_final"], crash_last=e["crash_last"], best=e["best"],
                     best_std=e["best_std"], best_step=e["best_step"], seeds=e["seeds"],
                     final_step=e["final_step"], last_steps=" ".join(str(s) for s in e["last_steps"]))
            out.append(r)
    return out


def write_powered_table(rows: Iterable[Mapping[str, Any]], out_dir: str | os.PathLike, *,
                        window: int = WINDOW, descriptions: Mapping[str, str] | None = None,
                        caption: str = "") -> tuple[str, str]:
    """Write the powered table as ``table_powered.md`` and ``table_powered.csv`` in ``out_dir``.

    Returns:
      ``(md_path, csv_path)``; the CSV has ``POWERED_CSV_COLUMNS``, full-precision floats.
    """
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    table = powered_table(rows, window)
    md_path, csv_path = os.path.join(out_dir, "table_powered.md"), os.path.join(out_dir, "table_powered.csv")
    with open(md_path, "w", encoding="utf-8") as f:
        f.write("# Table 1, powered\n\n" + powered_markdown(table, window=window, descriptions=descriptions,
                                                          caption=caption))
    with open(csv_path, "w", encoding="utf-8", newline="") as f:
        w = csv.DictWriter(f, fieldnames=POWERED_CSV_COLUMNS)
        w.writeheader()
        for r in powered_csv_rows(table):
            w.writerow({k: repr(v) if isinstance(v, float) else v for k, v in r.items()})
    return md_path, csv_path
