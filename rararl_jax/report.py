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
import itertools
import json
import math
import os
from collections import defaultdict
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from rararl_jax import stats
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



# --------------------------------------------------------------------------- Table 1 beside the paper's

# Where PAPER_TABLE1 comes from, its rows in the paper's order and its column headings.
PAPER_TABLE1_SOURCE = (
    "Pan et al. (2019), Table 1, \"Robustness of Models Measured by Average Best Catastrophe Reward "
    "Per Episode (Higher is better)\" (rararl_paper.tex, lines 447-465)"
)
PAPER_ROW_ORDER = ("dqn", "bsdqn", "bsdqnrand", "bsdqnadv", "bsdqnrandriskaverse", "bsdqnadvriskaverse")
PAPER_COLUMN_LABELS = {"none": "Normal", "random": "Random Perturb", "adversarial": "Adv. Perturb"}
AGREEMENT_ALPHA = 0.05  # an ordering "agrees" when the exact one-sided permutation p of Spearman's rho is below
EXACT_PERMUTATIONS_MAX_N = 8  # 8! = 40,320 orderings: enumerated; more: PERMUTATIONS random ones
PERMUTATIONS = 20_000


def average_ranks(values: Iterable[float]) -> np.ndarray:
    """Ranks 1..n of ``values`` (1 = the lowest), ties sharing the mean of their ranks."""
    x = np.asarray(list(values), np.float64)
    order = np.argsort(x, kind="stable")
    ranks = np.empty(x.size, np.float64)
    ranks[order] = np.arange(1, x.size + 1)
    for v in np.unique(x):
        tied = x == v
        ranks[tied] = ranks[tied].mean()
    return ranks


def spearman(a: Iterable[float], b: Iterable[float]) -> float:
    """Spearman's rank correlation of two equally long sequences (average ranks for ties); NaN if either is constant."""
    ra, rb = average_ranks(a), average_ranks(b)
    if ra.size != rb.size:
        raise ValueError(f"spearman of sequences of lengths {ra.size} and {rb.size}")
    da, db = ra - ra.mean(), rb - rb.mean()
    den = math.sqrt(float((da ** 2).sum() * (db ** 2).sum()))
    return float((da * db).sum() / den) if den > 0 else math.nan


def spearman_p(a: Sequence[float], b: Sequence[float]) -> float:
    """Exact one-sided permutation p-value of Spearman's rho: P(rho(a, permuted b) >= rho(a, b)).

    Every ordering of ``b`` is enumerated for ``n <= EXACT_PERMUTATIONS_MAX_N``
    (6 configs: 720), else ``PERMUTATIONS`` random ones from a fixed seed.
    NaN where rho is (a constant sequence).
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    rho = spearman(a, b)
    if not math.isfinite(rho):
        return math.nan
    if a.size <= EXACT_PERMUTATIONS_MAX_N:
        perms = np.array(list(itertools.permutations(range(a.size))))
    else:
        rng = np.random.default_rng(0)
        perms = np.array([rng.permutation(a.size) for _ in range(PERMUTATIONS)])
    ra, rb = average_ranks(a), average_ranks(b)
    da = ra - ra.mean()
    db = rb[perms] - rb.mean()  # [P, n]
    rhos = (db * da).sum(axis=1) / math.sqrt(float((da ** 2).sum() * (db[0] ** 2).sum()))
    return float(np.mean(rhos >= rho - 1e-12))


def _ordinal(k: int) -> str:
    suffix = "th" if 10 <= k % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(k % 10, "th")
    return f"{k}{suffix}"


def column_agreement(paper: Mapping[str, float], ours: Mapping[str, float],
                     alpha: float = AGREEMENT_ALPHA) -> dict[str, Any]:
    """How one column of ours agrees with the paper's, over the configs both have (in ``PAPER_ROW_ORDER``).

    Returns:
      ``{"configs": [...], "n", "rho", "p", "agrees"`` (p < ``alpha`` and rho > 0),
      ``"paper_best"`` (the paper's highest config), ``"rank_of_paper_best"``
      (its rank in ours, 1 = our highest, ties counted in its favour; None when
      we lack it), ``"our_best"`` (our highest, the first in the paper's order
      on a tie), ``"paper_mean", "our_mean"`` (column means over the shared configs)}.
    """
    configs = [c for c in PAPER_ROW_ORDER if c in paper and c in ours and is_finite(ours[c])]
    a = [float(paper[c]) for c in configs]
    b = [float(ours[c]) for c in configs]
    rho = spearman(a, b) if len(configs) >= 3 else math.nan
    p = spearman_p(a, b) if math.isfinite(rho) else math.nan
    paper_best = max((c for c in PAPER_ROW_ORDER if c in paper), key=lambda c: paper[c])
    rank = 1 + sum(v > ours[paper_best] for v in b) if paper_best in configs else None
    return {
        "configs": configs, "n": len(configs), "rho": rho, "p": p,
        "agrees": bool(math.isfinite(p) and p < alpha and rho > 0),
        "paper_best": paper_best, "rank_of_paper_best": rank,
        "our_best": configs[int(np.argmax(b))] if configs else None,
        "paper_mean": float(np.mean(a)) if a else math.nan, "our_mean": float(np.mean(b)) if b else math.nan,
    }


def condition_effect(col: Mapping[str, float], base: Mapping[str, float]) -> dict[str, Any]:
    """``col - base`` per config (the paper's configs both have): ``{"mean", "lower", "n"}`` (lower: how many < 0)."""
    d = [float(col[c]) - float(base[c]) for c in PAPER_ROW_ORDER
         if c in col and c in base and is_finite(col[c]) and is_finite(base[c])]
    return {"mean": float(np.mean(d)) if d else math.nan, "lower": int(sum(x < 0 for x in d)), "n": len(d)}


def powered_column(rows: Iterable[Mapping[str, Any]], condition: str, key: str = "last",
                   window: int = 3, level: float = stats.LEVEL) -> dict[str, stats.Interval]:
    """``[config] ->`` the powered statistic of :func:`rararl_jax.power.powered_table` for one condition.

    ``key``: ``"last"`` (each seed's mean over its config's last ``window``
    snapshots) or ``"final"`` (the last snapshot); the Interval is the seed
    mean with its ``level`` bootstrap interval over seeds, as there.
    """
    vals = window_values(rows, "catastrophe", condition, 1 if key == "final" else window)
    return {cfg: stats.bootstrap_interval(list(v.values()), level) for cfg, v in vals.items()}


def paper_comparison(rows: Iterable[Mapping[str, Any]], powered: Mapping[str, Mapping[str, Any]] | None = None,
                     *, key: str = "last", window: int = 3) -> dict[str, Any]:
    """The paper's Table 1 beside ours in its statistic (:func:`table1`) and in the powered one.

    Args:
      rows: curve rows (see the module docstring).
      powered: :func:`rararl_jax.power.powered_table` of the same rows, whose
        ``[config][condition][key]`` Interval is used; None: computed here
        (:func:`powered_column`, the same statistic).
      key: the powered statistic, ``"last"`` (mean of the last ``window``
        snapshots, the powered table's headline) or ``"final"``.

    Returns:
      ``{"cells": {config: {condition: {"paper", "best", "best_std", "best_step",
      "powered"}}}`` (our values None where the rows lack them), ``"agreement":
      {condition: {"best": column_agreement(...), "powered": ...}}``, ``"effects":
      {condition: {"vs": base condition, "paper", "best", "powered":
      condition_effect(...)}}`` (random and adversarial vs no perturbation,
      adversarial also vs random), ``"key", "window"}``; configs in
      :data:`PAPER_ROW_ORDER`, conditions :data:`PAPER_CONDITIONS`.
    """
    rows = list(rows)
    best = table1(rows)
    if powered is None:
        pow_cols = {cond: powered_column(rows, cond, key, window) for cond in PAPER_CONDITIONS}
    else:
        pow_cols = {cond: {cfg: by_cond[cond][key] for cfg, by_cond in powered.items()
                           if cond in by_cond and by_cond[cond].get(key) is not None} for cond in PAPER_CONDITIONS}
    cells: dict[str, dict[str, dict[str, Any]]] = {}
    for cfg in PAPER_ROW_ORDER:
        for cond in PAPER_CONDITIONS:
            b = best.get(cfg, {}).get(cond)
            cells.setdefault(cfg, {})[cond] = {
                "paper": PAPER_TABLE1[cfg][cond],
                "best": None if b is None else b["best"], "best_std": None if b is None else b["std"],
                "best_step": None if b is None else b["step"], "powered": pow_cols[cond].get(cfg),
            }

    def column(cond: str, stat: str) -> dict[str, float]:
        out = {}
        for cfg in PAPER_ROW_ORDER:
            v = cells[cfg][cond]["paper" if stat == "paper" else stat]
            if v is not None:
                out[cfg] = float(v.mean if isinstance(v, stats.Interval) else v)
        return out

    cols = {stat: {cond: column(cond, stat) for cond in PAPER_CONDITIONS} for stat in ("paper", "best", "powered")}
    agreement = {cond: {stat: column_agreement(cols["paper"][cond], cols[stat][cond]) for stat in ("best", "powered")}
                 for cond in PAPER_CONDITIONS}
    for cond in PAPER_CONDITIONS:
        inside = [cfg for cfg in PAPER_ROW_ORDER if cells[cfg][cond]["powered"] is not None
                  and cells[cfg][cond]["powered"].lo <= cells[cfg][cond]["paper"] <= cells[cfg][cond]["powered"].hi]
        agreement[cond]["powered"]["paper_inside"] = len(inside)
    effects: dict[str, list[dict[str, Any]]] = {}
    for cond, bases in (("random", ("none",)), ("adversarial", ("none", "random"))):
        effects[cond] = [{"vs": base, **{stat: condition_effect(cols[stat][cond], cols[stat][base])
                                         for stat in ("paper", "best", "powered")}} for base in bases]
    return {"cells": cells, "agreement": agreement, "effects": effects, "key": key, "window": window}


def _fmt_rho(ag: Mapping[str, Any]) -> str:
    if ag["n"] < 3:
        return f"too few configs to rank ({ag['n']})"
    if not math.isfinite(ag["rho"]):
        return "no ordering (all our values are equal)"
    verdict = "agrees" if ag["agrees"] else "does not agree"
    return f"{verdict} (Spearman ρ = {ag['rho']:+.2f}, exact one-sided p = {ag['p']:.3f})"


def _fmt_effect(e: Mapping[str, Any], sign: str = "") -> str:
    if e["n"] == 0:
        return "no shared configs"
    return f"{e['lower']} of {e['n']} lower (mean {e['mean']:+.2f}{', ' + sign if sign else ''})"


def _sign_word(ours: float, paper: float) -> str:
    if not (math.isfinite(ours) and math.isfinite(paper)):
        return "cannot be compared"
    return "agrees in sign" if np.sign(ours) == np.sign(paper) else "has the opposite sign"


def agreement_sentence(comparison: Mapping[str, Any], condition: str) -> str:
    """One sentence on how a condition column of ours agrees with the paper's, generated from the numbers.

    It states: whether our ordering of the configs agrees with the paper's
    (Spearman's rho and its exact one-sided permutation p, :func:`column_agreement`),
    by the best snapshot and by the powered statistic; where the paper's best
    config ranks in ours and which is ours; the column means (magnitude) and,
    for the powered statistic, in how many configs the paper's value lies in
    our 95% interval; and, for the perturbed columns, the condition's effect
    (the change from the no-perturbation column, and for the adversary from the
    random one) in the paper and in ours, and whether its sign agrees.
    """
    ag_b, ag_p = comparison["agreement"][condition]["best"], comparison["agreement"][condition]["powered"]
    stat = "last-" + str(comparison["window"]) if comparison["key"] == "last" else "final"
    pb = ag_b["paper_best"]

    def rank(ag):
        r = ag["rank_of_paper_best"]
        return "missing" if r is None else f"{_ordinal(r)} of {ag['n']}"

    def ratio(ag):
        if not (math.isfinite(ag["our_mean"]) and math.isfinite(ag["paper_mean"]) and ag["paper_mean"]):
            return ""
        return f" ({ag['our_mean'] / ag['paper_mean']:.1f}x the paper's)"

    parts = [
        f"ordering of the configs {_fmt_rho(ag_b)} by the best snapshot and {_fmt_rho(ag_p)} by the powered "
        f"{stat} statistic",
        f"the paper's best, {pb}, is our {rank(ag_b)} by the best snapshot and our {rank(ag_p)} powered "
        f"(our best: {ag_b['our_best']} / {ag_p['our_best']})",
        f"column mean {ag_b['paper_mean']:.2f} in the paper, ours {ag_b['our_mean']:.2f} by the best snapshot"
        f"{ratio(ag_b)} and {ag_p['our_mean']:.2f} powered{ratio(ag_p)}, with the paper's value inside our 95% "
        f"interval for {ag_p.get('paper_inside', 0)} of {ag_p['n']} configs",
    ]
    for e in comparison["effects"].get(condition, []):
        parts.append(
            f"change from {PAPER_COLUMN_LABELS[e['vs']]}: the paper {_fmt_effect(e['paper'])}, ours "
            f"{_fmt_effect(e['best'], _sign_word(e['best']['mean'], e['paper']['mean']))} by the best snapshot and "
            f"{_fmt_effect(e['powered'], _sign_word(e['powered']['mean'], e['paper']['mean']))} powered")
    if ag_b["n"] == 0 and ag_p["n"] == 0:
        parts = ["none of the paper's configs is in our rows"]
    label, ours = PAPER_COLUMN_LABELS[condition], CONDITION_LABELS[condition]
    return f"**{label}**{'' if ours == label else f' ({ours})'}: " + "; ".join(parts) + "."


def paper_comparison_markdown(rows: Iterable[Mapping[str, Any]],
                              powered: Mapping[str, Mapping[str, Any]] | None = None, *, key: str = "last",
                              window: int = 3, caption: str = "") -> str:
    """The paper's Table 1 beside ours as one markdown table, with one generated sentence per column beneath it.

    Rows: the paper's six configs in its order; per condition (Normal, Random,
    Adv. Perturb) three columns: the paper's number, ours in the paper's
    statistic (best snapshot's seed mean ± std across seeds, :func:`table1`) and
    ours powered (the seed mean [95% bootstrap interval over seeds] of ``key``,
    :func:`rararl_jax.power.powered_table`); ``—`` where our rows lack a
    config. Each sub-column's highest value is bold (the paper bolds its
    column's best). Beneath: :func:`agreement_sentence` for each column.

    Args:
      rows, powered, key, window: as for :func:`paper_comparison`.
      caption: text above the table (default: what the columns are).
    """
    comp = paper_comparison(rows, powered, key=key, window=window)
    cells = comp["cells"]
    stat = f"mean of the last {window} snapshots" if key == "last" else "the final snapshot"
    caption = caption or (
        "**Table 1 beside the paper's.** Catastrophe reward per episode (higher is better; r_cat = -2.5 per "
        f"step with damage or stuck). **paper**: {PAPER_TABLE1_SOURCE}. **best**: ours in the paper's "
        "statistic, the best snapshot's seed mean ± std across seeds (max over snapshots: optimistic). "
        f"**powered**: ours, each seed's {stat}, the seed mean [95% bootstrap interval over seeds]. "
        "Bold: each column's highest.")

    def value(cfg, cond, stat_):
        v = cells[cfg][cond][stat_]
        return None if v is None else round(float(v.mean if isinstance(v, stats.Interval) else v), 2)

    top = {(cond, s): max((v for cfg in PAPER_ROW_ORDER if (v := value(cfg, cond, s)) is not None), default=None)
           for cond in PAPER_CONDITIONS for s in ("paper", "best", "powered")}

    def fmt(cfg, cond, stat_):
        c = cells[cfg][cond]
        if c[stat_] is None:
            return "—"
        if stat_ == "paper":
            text = f"{c['paper']:.2f}"
        elif stat_ == "best":
            text = f"{c['best']:.2f} ± {c['best_std']:.2f}"
        else:
            iv = c["powered"]
            text = f"{iv.mean:.2f}" if iv.n < 2 else f"{iv.mean:.2f} [{iv.lo:.2f}, {iv.hi:.2f}]"
        return f"**{text}**" if value(cfg, cond, stat_) == top[(cond, stat_)] else text

    head = ["Exp"] + [f"{PAPER_COLUMN_LABELS[cond]}: {s}" if s == "paper" else s
                      for cond in PAPER_CONDITIONS for s in ("paper", "best", "powered")]
    lines = [caption, "", "| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for cfg in PAPER_ROW_ORDER:
        lines.append(f"| {cfg} | " + " | ".join(fmt(cfg, cond, s) for cond in PAPER_CONDITIONS
                                                 for s in ("paper", "best", "powered")) + " |")
    lines += ["", f"**Agreement, per column**, computed from the numbers above: an ordering *agrees* when "
                  f"Spearman's ρ between the paper's and our values over the configs both have is positive with "
                  f"an exact one-sided permutation p below {AGREEMENT_ALPHA:g}; ranks count 1 as the highest "
                  "(best) config; a change is the column minus another, per config.", ""]
    lines += [f"- {agreement_sentence(comp, cond)}" for cond in PAPER_CONDITIONS]
    return "\n".join(lines) + "\n"


def write_paper_comparison(rows: Iterable[Mapping[str, Any]], out_dir: str | os.PathLike, *,
                           powered: Mapping[str, Mapping[str, Any]] | None = None, key: str = "last",
                           window: int = 3, note: str = "") -> Path:
    """Write :func:`paper_comparison_markdown` to ``out_dir/paper_table1.md`` (folder created); its path.

    ``note``: a line appended under the title (e.g. the scale, seeds and adversary).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "paper_table1.md"
    head = "# Table 1 beside the paper's\n\n" + (f"{note}\n\n" if note else "")
    path.write_text(head + paper_comparison_markdown(rows, powered, key=key, window=window), encoding="utf-8")
    return path
