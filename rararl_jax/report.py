"""Table 1 in the paper's form from evaluation rows (DESIGN.md sec. 6).

Pure NumPy; no JAX. Input is a list of *curve rows*, one per (config, seed,
snapshot step, test condition), as written by the evaluator (the format, I/O
and grouping: :mod:`rararl_jax.rows`).

Output: Table 1 in the paper's form (Pan et al., ICRA 2019: best average
catastrophe reward per episode over snapshots, higher is better;
:func:`table1`, :func:`table1_markdown`, :func:`write_table1`). Elsewhere, from
the same rows: the paper's own numbers beside ours
(:mod:`rararl_jax.paper_table`), the powered form (final snapshot and the mean
of the last three, each with a 95% bootstrap interval over seeds, and the
share of episodes with a crash; :mod:`rararl_jax.power`), the four claims the
paper draws from them (:mod:`rararl_jax.claims`), the results index
(:mod:`rararl_jax.results`) and the figures (:mod:`rararl_jax.curves`,
:mod:`rararl_jax.figures`). The names they share (configs, conditions,
labels, colours) are in :mod:`rararl_jax.names`.
"""

from __future__ import annotations

import csv
import os
from typing import Any, Iterable, Mapping

import numpy as np

from rararl_jax.mdtable import markdown_table
from rararl_jax.names import (  # noqa: F401 (the names before rararl_jax.names, still importable from here)
    CONDITION_LABELS, CONDITION_ORDER, CONFIG_COLORS, CONFIG_ORDER, METRIC_LABELS, METRICS, PAPER_CONDITIONS,
    REFERENCE_ROW, ROW_LABELS, ordered_conditions, ordered_configs, row_label,
)
from rararl_jax.rows import (  # noqa: F401 (the curve rows' helpers before rararl_jax.rows, still importable from here)
    curve, is_finite, load_rows, save_rows, seed_values, window_values,
)

TABLE1_METRIC = (
    "best average catastrophe reward per episode (higher is better): max over "
    "training snapshots of the seed-mean catastrophe reward; ± is the std "
    "across seeds at that snapshot"
)


def table1(rows: Iterable[Mapping[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """Table 1: best average catastrophe reward per episode, per config and condition.

    For each (config, condition) the catastrophe reward is averaged over seeds
    at each snapshot step; "best" is the max over steps of that seed average
    (ties go to the earliest step), "std" the std across seeds (ddof=0) at
    that step, 0 for a single seed.

    Args:
      rows: curve rows (see module docstring).

    Returns:
      ``table[config][condition] = {"best": float, "std": float, "step": int,
      "seeds": int}``, configs in :func:`ordered_configs` order and conditions
      in :func:`ordered_conditions` order; pairs absent from ``rows`` are left out.
    """
    rows = list(rows)
    cond_order = ordered_conditions(r["condition"] for r in rows)
    grouped = {cond: seed_values(rows, "catastrophe", cond) for cond in cond_order}
    table: dict[str, dict[str, dict[str, Any]]] = {}
    for cfg in ordered_configs(r["config"] for r in rows):
        for cond in cond_order:
            by_step = grouped[cond].get(cfg)
            if not by_step:
                continue
            steps, mean, _, _ = curve(by_step)
            i = int(np.argmax(mean))
            seed_means = np.array([m for m, _ in by_step[int(steps[i])].values()])
            table.setdefault(cfg, {})[cond] = {
                "best": float(mean[i]),
                "std": float(seed_means.std()),
                "step": int(steps[i]),
                "seeds": int(seed_means.size),
            }
    return table


def _fmt_cell(entry: Mapping[str, Any] | None, bold: bool) -> str:
    if entry is None:
        return "—"
    s = f"{entry['best']:.2f} ± {entry['std']:.2f}"
    return f"**{s}**" if bold else s


def table_conditions(table: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The paper's three columns, then whichever others the table has."""
    present = {c for by_cond in table.values() for c in by_cond}
    return ordered_conditions(present | set(PAPER_CONDITIONS))


def table1_markdown(table: Mapping[str, Mapping[str, Mapping[str, Any]]], caption: str = "") -> str:
    """Render a ``table1`` result as a markdown table like the paper's Table 1.

    Rows are configs (CONFIG_ORDER first, the reference row last), columns No
    / Random / Adv. Perturb and any other condition the table has; cells read
    ``best ± std`` to two decimals, missing cells ``—``. The highest value of
    each column among the learned configs (compared as displayed) is bold.

    Args:
      table: output of ``table1``.
      caption: line put above the table; omitted when empty.

    Returns:
      The markdown text, ending with a newline.
    """
    configs = ordered_configs(table)
    conditions = table_conditions(table)
    best_per_col = {}
    for cond in conditions:
        vals = [round(table[c][cond]["best"], 2) for c in configs if cond in table[c] and c != REFERENCE_ROW]
        if vals:
            best_per_col[cond] = max(vals)
    lines = []
    if caption:
        lines += [caption, ""]
    body = []
    for cfg in configs:
        cells = [row_label(cfg)]
        for cond in conditions:
            e = table[cfg].get(cond)
            bold = e is not None and cfg != REFERENCE_ROW and round(e["best"], 2) == best_per_col.get(cond)
            cells.append(_fmt_cell(e, bold))
        body.append(cells)
    lines += markdown_table(["Exp"] + [CONDITION_LABELS.get(c, c) for c in conditions], body)
    return "\n".join(lines) + "\n"


def table1_caption(scale: str, seeds: Any, note: str = "") -> str:
    """Table 1's caption: what its numbers are, the scale and the seeds, and ``note`` after them."""
    cap = f"**Table 1.** {TABLE1_METRIC}. Scale: `{scale}`, seeds: {seeds}."
    return f"{cap} {note}".strip() if note else cap


def write_table1(
    rows: Iterable[Mapping[str, Any]],
    out_dir: str | os.PathLike,
    *,
    scale: str,
    seeds: int,
    note: str = "",
) -> tuple[str, str]:
    """Write Table 1 as ``table1.md`` and ``table1.csv`` in ``out_dir``.

    Args:
      rows: curve rows (see module docstring).
      out_dir: output folder, created if needed.
      scale: name of the run scale (e.g. ``"smoke"``, ``"paper"``) for the caption.
      seeds: number of seeds trained, for the caption.
      note: extra text appended to the caption.

    Returns:
      ``(md_path, csv_path)``. The CSV has columns
      ``config,condition,best,std,step,seeds`` with full-precision floats.
    """
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    table = table1(rows)
    md_path = os.path.join(out_dir, "table1.md")
    csv_path = os.path.join(out_dir, "table1.csv")
    with open(md_path, "w", encoding="utf-8") as f:
        f.write(table1_markdown(table, table1_caption(scale, seeds, note)))
    with open(csv_path, "w", encoding="utf-8", newline="") as f:
        w = csv.writer(f)
        w.writerow(["config", "condition", "best", "std", "step", "seeds"])
        for cfg, by_cond in table.items():
            for cond, e in by_cond.items():
                w.writerow([cfg, cond, repr(e["best"]), repr(e["std"]), e["step"], e["seeds"]])
    return md_path, csv_path


__all__ = ["TABLE1_METRIC", "table1", "table1_caption", "table1_markdown", "table_conditions", "write_table1"]
