"""Table 1 beside the paper's: its transcribed numbers, ours in its statistic and powered, agreement per column.

The paper's Table 1 (Pan et al., ICRA 2019, :data:`PAPER_TABLE1`) against ours
from curve rows (:mod:`rararl_jax.rows`): in the paper's statistic, the best
snapshot (:func:`rararl_jax.report.table1`), and in the powered one
(:func:`rararl_jax.power.powered_table`). Per column, whether our ordering of
the configs agrees with the paper's (Spearman's rho and its exact permutation
p, :mod:`rararl_jax.stats`), where the paper's best config ranks in ours, and
each perturbation's effect; :func:`paper_comparison_markdown` writes it all as
one table with a generated sentence per column (``paper_table1.md``). Pure NumPy.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from rararl_jax import stats
from rararl_jax.mdtable import markdown_table
from rararl_jax.names import CONDITION_LABELS, PAPER_CONDITIONS
from rararl_jax.report import table1
from rararl_jax.rows import is_finite, window_values

# Pan et al. (2019), Table 1 (TORCS): best average catastrophe reward per episode.
PAPER_TABLE1 = {
    "dqn": {"none": -0.80, "random": -3.0, "adversarial": -4.0},
    "bsdqn": {"none": -0.90, "random": -1.1, "adversarial": -2.5},
    "bsdqnrand": {"none": -0.10, "random": -1.0, "adversarial": -2.1},
    "bsdqnrandriskaverse": {"none": -0.09, "random": -0.4, "adversarial": -2.0},
    "bsdqnadv": {"none": -0.30, "random": -0.5, "adversarial": -1.0},
    "bsdqnadvriskaverse": {"none": -0.08, "random": -0.1, "adversarial": -0.1},
}
# Where PAPER_TABLE1 comes from, its rows in the paper's order and its column headings.
PAPER_TABLE1_SOURCE = (
    "Pan et al. (2019), Table 1, \"Robustness of Models Measured by Average Best Catastrophe Reward "
    "Per Episode (Higher is better)\" (rararl_paper.tex, lines 447-465)"
)
PAPER_ROW_ORDER = ("dqn", "bsdqn", "bsdqnrand", "bsdqnadv", "bsdqnrandriskaverse", "bsdqnadvriskaverse")
PAPER_COLUMN_LABELS = {"none": "Normal", "random": "Random Perturb", "adversarial": "Adv. Perturb"}
AGREEMENT_ALPHA = 0.05  # an ordering "agrees" when the exact one-sided permutation p of Spearman's rho is below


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
    rho = stats.spearman(a, b) if len(configs) >= 3 else math.nan
    p = stats.spearman_p(a, b) if math.isfinite(rho) else math.nan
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
    lines = [caption, ""] + markdown_table(head, [[cfg] + [fmt(cfg, cond, s) for cond in PAPER_CONDITIONS
                                                           for s in ("paper", "best", "powered")]
                                                  for cfg in PAPER_ROW_ORDER])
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


__all__ = ["AGREEMENT_ALPHA", "PAPER_COLUMN_LABELS", "PAPER_ROW_ORDER", "PAPER_TABLE1", "PAPER_TABLE1_SOURCE",
           "agreement_sentence", "column_agreement", "condition_effect", "paper_comparison",
           "paper_comparison_markdown", "powered_column", "write_paper_comparison"]
