"""Tables, claims and a results index from evaluation rows (DESIGN.md sec. 6).

Pure NumPy; no JAX. The figures (learning curves, TD credit, filmstrips,
training curves) live in :mod:`rararl_jax.figures`, which reads the same rows.

Input is a list of *curve rows*, one per (config, seed, snapshot step,
test condition), as written by the evaluator::

    {"config": str, "seed": int, "step": int, "condition": "none"|"random"|"adversarial",
     "total_progress": float, "pure_progress": float, "catastrophe": float,
     "total_progress_std": float, "pure_progress_std": float, "catastrophe_std": float,
     "episodes": int, "td_p": float (optional), "td_a": float (optional)}

The metrics are per-episode means over the evaluation episodes of that snapshot
(``*_std`` their std over episodes); ``td_p`` / ``td_a`` are the appendix's
cumulative temporal value differences TD_P / TD_A, eqs. (vdiff_pro, vdiff_adv).

Outputs follow the paper (Pan et al., ICRA 2019): Table 1 (best average
catastrophe reward per episode, higher is better) and the results index; the
four claims the paper draws from them are checked in :mod:`rararl_jax.claims`.
The grouping helpers (:func:`seed_values`, :func:`curve`) are shared with the
figures.
"""

from __future__ import annotations

import csv
import datetime as _dt
import json
import math
import os
import platform
from collections import defaultdict
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from rararl_jax.config import CONFIG_NAMES

CONFIG_ORDER = CONFIG_NAMES  # display order: the paper's Table 1 rows
CONDITION_ORDER = ("none", "random", "adversarial")
CONDITION_LABELS = {
    "none": "No Perturb",
    "random": "Random Perturb",
    "adversarial": "Adv. Perturb",
}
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
    """Known configs in CONFIG_ORDER, then any others alphabetically."""
    present = set(configs)
    known = [c for c in CONFIG_ORDER if c in present]
    return known + sorted(present - set(CONFIG_ORDER))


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
      "seeds": int}``, configs in CONFIG_ORDER first and conditions in
      CONDITION_ORDER; pairs absent from ``rows`` are left out.
    """
    rows = list(rows)
    conditions = {r["condition"] for r in rows}
    cond_order = [c for c in CONDITION_ORDER if c in conditions] + sorted(
        conditions - set(CONDITION_ORDER)
    )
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


def table1_markdown(table: Mapping[str, Mapping[str, Mapping[str, Any]]], caption: str = "") -> str:
    """Render a ``table1`` result as a markdown table like the paper's Table 1.

    Rows are configs (CONFIG_ORDER first), columns No / Random / Adv. Perturb;
    cells read ``best ± std`` to two decimals, missing cells ``—``. The highest
    value of each column (compared as displayed) is bold.

    Args:
      table: output of ``table1``.
      caption: line put above the table; omitted when empty.

    Returns:
      The markdown text, ending with a newline.
    """
    configs = ordered_configs(table)
    best_per_col = {}
    for cond in CONDITION_ORDER:
        vals = [round(table[c][cond]["best"], 2) for c in configs if cond in table[c]]
        if vals:
            best_per_col[cond] = max(vals)
    lines = []
    if caption:
        lines += [caption, ""]
    lines.append("| Exp | " + " | ".join(CONDITION_LABELS[c] for c in CONDITION_ORDER) + " |")
    lines.append("|---|" + "---:|" * len(CONDITION_ORDER))
    for cfg in configs:
        cells = []
        for cond in CONDITION_ORDER:
            e = table[cfg].get(cond)
            bold = e is not None and round(e["best"], 2) == best_per_col.get(cond)
            cells.append(_fmt_cell(e, bold))
        lines.append(f"| {cfg} | " + " | ".join(cells) + " |")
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


# --------------------------------------------------------------------------- index


def _holds_word(h: bool | None) -> str:
    return {True: "holds", False: "does not hold", None: "unknown"}[h]


def _fmt_wall(v: Any) -> str:
    if not is_finite(v):
        return str(v)
    s = float(v)
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{s:.0f} s ({int(h)}h {int(m):02d}m {sec:04.1f}s)"


def write_index(
    out_dir: str | os.PathLike,
    *,
    table: Mapping[str, Mapping[str, Mapping[str, Any]]],
    claims: Sequence[Mapping[str, Any]],
    figures: Mapping[str, str],
    meta: Mapping[str, Any],
) -> str:
    """Write ``index.md``: Table 1, figures, claims and run metadata.

    Args:
      out_dir: folder of the report, created if needed; figure links are made
        relative to it.
      table: output of ``table1``.
      claims: output of :func:`rararl_jax.claims.summarize_claims`.
      figures: caption -> PNG path (absolute, or relative to the cwd).
      meta: run metadata. Known keys: ``date`` (default: now, UTC), ``machine``
        (default: this host), ``wall_time_s`` (seconds) or ``wall_time``,
        ``scale``, ``seeds``, ``notes`` (str or list of str); any other keys
        are listed as they are.

    Returns:
      The path of ``index.md``.
    """
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    meta = dict(meta)
    date = meta.pop("date", None) or _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    machine = meta.pop("machine", None) or f"{platform.node()} ({platform.platform()}, {os.cpu_count()} CPUs)"
    wall = meta.pop("wall_time_s", None)
    wall = _fmt_wall(wall) if wall is not None else meta.pop("wall_time", "unknown")
    meta.pop("wall_time", None)
    scale = meta.pop("scale", "unknown")
    seeds = meta.pop("seeds", "unknown")
    notes = meta.pop("notes", None)

    lines = ["# RARARL reproduction report", ""]
    lines += ["## Table 1", "", table1_markdown(table, _table1_caption(scale, seeds))]
    lines += ["## Claims", ""]
    for c in claims:
        lines.append(f"- **{_holds_word(c['holds'])}** — {c['claim']}  ")
        lines.append(f"  Evidence: {c['evidence']}")
    lines.append("")
    lines += ["## Figures", ""]
    for caption, p in figures.items():
        rel = os.path.relpath(os.path.abspath(p), os.path.abspath(out_dir)).replace(os.sep, "/")
        lines += [f"### {caption}", "", f"![{caption}]({rel})", ""]
    lines += ["## Metadata", "",
              f"- date: {date}", f"- machine: {machine}", f"- wall time: {wall}",
              f"- scale: {scale}", f"- seeds: {seeds}"]
    for k, v in meta.items():
        lines.append(f"- {k}: {v}")
    if notes:
        lines.append("- notes:")
        for n in [notes] if isinstance(notes, str) else notes:
            lines.append(f"  - {n}")
    path = os.path.join(out_dir, "index.md")
    with open(path, "w", encoding="utf-8") as f:
        f.write("\n".join(lines) + "\n")
    return path
