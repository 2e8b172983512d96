"""Tables, claims and a results index from evaluation rows (DESIGN.md sec. 6).

Pure NumPy; no JAX. The figures (learning curves, TD credit, filmstrips,
training curves) live in :mod:`rararl_jax.figures`, which reads the same rows.

Input is a list of *curve rows*, one per (config, seed, snapshot step,
test condition), as written by the evaluator::

    {"config": str, "seed": int, "step": int, "condition": str (CONDITION_ORDER),
     "total_progress": float, "pure_progress": float, "catastrophe": float,
     "crashed": float (optional), "total_progress_std": float, "pure_progress_std": float,
     "catastrophe_std": float, "episodes": int, "td_p": float (optional), "td_a": float (optional)}

The metrics are per-episode means over the evaluation episodes of that snapshot
(``*_std`` their std over episodes); ``crashed`` is the share of those episodes
with a catastrophe step; ``td_p`` / ``td_a`` are the appendix's cumulative
temporal value differences TD_P / TD_A, eqs. (vdiff_pro, vdiff_adv). The
scripted limit driver, a fixed reference, has rows with ``config`` =
``REFERENCE_ROW`` and one step (0) and seed (0).

Outputs: Table 1 in the paper's form (Pan et al., ICRA 2019: best average
catastrophe reward per episode over snapshots, higher is better;
:func:`table1`) and in the powered form (final snapshot and the mean of the
last three, each with a 95% bootstrap interval over seeds, and the share of
episodes with a crash; :mod:`rararl_jax.power`); the four claims the paper
draws from them are checked in :mod:`rararl_jax.claims`, and the results index
is written by :mod:`rararl_jax.results`. The grouping helpers
(:func:`seed_values`, :func:`curve`, :func:`window_values`) are shared with the
figures, the powered table and the claims.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections import defaultdict
from typing import Any, Iterable, Mapping

import numpy as np

from rararl_jax.config import CONFIG_NAMES

# The paper's six configurations, Table 1's rows in display order (a reference configuration
# such as ``advscripted`` is trained by ``reproduce`` but is an attacker, not a row).
CONFIG_ORDER = tuple(c for c in CONFIG_NAMES if c != "advscripted")
REFERENCE_ROW = "scripted_driver"  # the scripted limit driver: a fixed victim of every attacker
PAPER_CONDITIONS = ("none", "random", "adversarial")  # the paper's three test conditions
# ... and the two fixed attackers of every driver: the scripted wall seeker and an
# adversary trained against the scripted driver (the ``advscripted`` reference run).
CONDITION_ORDER = PAPER_CONDITIONS + ("wall_seeker", "advscripted")
CONDITION_LABELS = {
    "none": "No Perturb",
    "random": "Random Perturb",
    "adversarial": "Adv. Perturb",
    "wall_seeker": "Wall seeker",
    "advscripted": "Adv. vs scripted",
}
ROW_LABELS = {REFERENCE_ROW: "*scripted driver*"}
METRICS = ("total_progress", "pure_progress", "catastrophe")
METRIC_LABELS = {
    "total_progress": "Total progress / episode",
    "pure_progress": "Pure progress / episode",
    "catastrophe": "Catastrophe reward / episode",
}
TABLE1_METRIC = (
    "best average catastrophe reward per episode (higher is better): max over "
    "training snapshots of the seed-mean catastrophe reward; ± is the std "
    "across seeds at that snapshot"
)
# Pan et al. (2019), Table 1 (TORCS): best average catastrophe reward per episode.
PAPER_TABLE1 = {
    "dqn": {"none": -0.80, "random": -3.0, "adversarial": -4.0},
    "bsdqn": {"none": -0.90, "random": -1.1, "adversarial": -2.5},
    "bsdqnrand": {"none": -0.10, "random": -1.0, "adversarial": -2.1},
    "bsdqnrandriskaverse": {"none": -0.09, "random": -0.4, "adversarial": -2.0},
    "bsdqnadv": {"none": -0.30, "random": -0.5, "adversarial": -1.0},
    "bsdqnadvriskaverse": {"none": -0.08, "random": -0.1, "adversarial": -0.1},
}
CONFIG_COLORS = {
    "dqn": "tab:gray",
    "bsdqn": "tab:brown",
    "bsdqnrand": "tab:orange",
    "bsdqnrandriskaverse": "tab:red",
    "bsdqnadv": "tab:green",
    "bsdqnadvriskaverse": "tab:purple",
}


# --------------------------------------------------------------------------- rows I/O


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def save_rows(rows: Iterable[Mapping[str, Any]], path: str | os.PathLike) -> str:
    """Write curve rows as JSON Lines, one row per line.

    NumPy scalars and arrays are converted to plain Python values.

    Args:
      rows: iterable of curve-row dicts.
      path: output file; parent folders are created.

    Returns:
      The path written, as a string.
    """
    path = os.fspath(path)
    parent = os.path.dirname(path)
    if parent:
        os.makedirs(parent, exist_ok=True)
    with open(path, "w", encoding="utf-8") as f:
        for row in rows:
            f.write(json.dumps(dict(row), default=_json_default) + "\n")
    return path


def load_rows(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Read curve rows from a JSON Lines file written by ``save_rows``.

    Args:
      path: the JSONL file; blank lines are skipped.

    Returns:
      The rows, a list of dicts, in file order.
    """
    rows = []
    with open(os.fspath(path), encoding="utf-8") as f:
        for line in f:
            line = line.strip()
            if line:
                rows.append(json.loads(line))
    return rows


# --------------------------------------------------------------------------- grouping


def ordered_configs(configs: Iterable[str]) -> list[str]:
    """Known configs in CONFIG_ORDER, then any others alphabetically, the reference row last."""
    present = set(configs)
    known = [c for c in CONFIG_ORDER if c in present]
    ref = [REFERENCE_ROW] if REFERENCE_ROW in present else []
    return known + sorted(present - set(CONFIG_ORDER) - {REFERENCE_ROW}) + ref


def ordered_conditions(conditions: Iterable[str]) -> list[str]:
    """Conditions in CONDITION_ORDER, then any others alphabetically."""
    present = set(conditions)
    return [c for c in CONDITION_ORDER if c in present] + sorted(present - set(CONDITION_ORDER))


def row_label(config: str) -> str:
    """How a table names a config's row (the reference row in italics)."""
    return ROW_LABELS.get(config, config)


def is_finite(x: Any) -> bool:
    return x is not None and isinstance(x, (int, float, np.number)) and math.isfinite(float(x))


def seed_values(
    rows: Iterable[Mapping[str, Any]], key: str, condition: str | None = None
) -> dict[str, dict[int, dict[int, tuple[float, float]]]]:
    """Group ``rows[key]`` as ``[config][step][seed] -> (mean, episode std)``.

    Several rows for the same (config, step, seed) are averaged. Rows whose
    ``key`` is missing or not finite are skipped; ``condition`` filters rows.
    """
    acc: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for r in rows:
        if condition is not None and r["condition"] != condition:
            continue
        v = r.get(key)
        if not is_finite(v):
            continue
        s = r.get(f"{key}_std", 0.0)
        s = float(s) if is_finite(s) else 0.0
        acc[r["config"]][int(r["step"])][int(r["seed"])].append((float(v), s))
    out: dict = {}
    for cfg, by_step in acc.items():
        out[cfg] = {}
        for step, by_seed in by_step.items():
            out[cfg][step] = {
                seed: (float(np.mean([m for m, _ in vs])), float(np.mean([s for _, s in vs])))
                for seed, vs in by_seed.items()
            }
    return out


def curve(by_step: Mapping[int, Mapping[int, tuple[float, float]]]):
    """Seed-mean curve and band over steps.

    Returns:
      (steps [N], mean [N], band [N], seeds [N]); band is the std across seeds
      (ddof=0) where a step has several seeds, else that seed's episode std.
    """
    steps = np.array(sorted(by_step), dtype=np.int64)
    mean, band, n = [], [], []
    for st in steps:
        vals = list(by_step[int(st)].values())
        means = np.array([m for m, _ in vals])
        mean.append(means.mean())
        band.append(means.std() if len(vals) > 1 else vals[0][1])
        n.append(len(vals))
    return steps, np.array(mean), np.array(band), np.array(n)


def window_values(rows: Iterable[Mapping[str, Any]], key: str, condition: str,
                  window: int = 3) -> dict[str, dict[int, float]]:
    """``[config][seed] ->`` the mean of ``rows[key]`` over that config's last ``window`` snapshot steps.

    ``window=1`` is the final snapshot. A seed missing at some of those steps
    is averaged over the ones it has.
    """
    out: dict[str, dict[int, float]] = {}
    for cfg, by_step in seed_values(rows, key, condition).items():
        last = sorted(by_step)[-window:]
        per_seed: dict[int, list[float]] = defaultdict(list)
        for st in last:
            for seed, (m, _) in by_step[st].items():
                per_seed[seed].append(m)
        out[cfg] = {seed: float(np.mean(v)) for seed, v in sorted(per_seed.items())}
    return out


# --------------------------------------------------------------------------- Table 1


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
    lines.append("| Exp | " + " | ".join(CONDITION_LABELS.get(c, c) for c in conditions) + " |")
    lines.append("|---|" + "---:|" * len(conditions))
    for cfg in configs:
        cells = []
        for cond in conditions:
            e = table[cfg].get(cond)
            bold = e is not None and cfg != REFERENCE_ROW and round(e["best"], 2) == best_per_col.get(cond)
            cells.append(_fmt_cell(e, bold))
        lines.append(f"| {row_label(cfg)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _table1_caption(scale: str, seeds: Any, note: str = "") -> str:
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
        f.write(table1_markdown(table, _table1_caption(scale, seeds, note)))
    with open(csv_path, "w", encoding="utf-8", newline="") as f:
        w = csv.writer(f)
        w.writerow(["config", "condition", "best", "std", "step", "seeds"])
        for cfg, by_cond in table.items():
            for cond, e in by_cond.items():
                w.writerow([cfg, cond, repr(e["best"]), repr(e["std"]), e["step"], e["seeds"]])
    return md_path, csv_path
