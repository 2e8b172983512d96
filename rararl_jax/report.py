"""Tables, figures and a results index from evaluation rows (DESIGN.md sec. 6).

Pure NumPy / matplotlib; no JAX. Figures are drawn on ``matplotlib.figure.Figure``
objects saved through the Agg canvas, never through ``pyplot``, so importing
this module leaves the user's matplotlib backend alone and no global figure
state accumulates.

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
catastrophe reward per episode, higher is better), the learning curves of
Figs. 3-5 (three subplots, blue line at xi), the filmstrip of Fig. 6, and the
four claims the paper draws from them.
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
from matplotlib.figure import Figure

from rararl_jax.config import CONFIG_NAMES
from matplotlib.ticker import FuncFormatter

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
_CONFIG_COLORS = {
    "dqn": "tab:gray",
    "bsdqn": "tab:brown",
    "bsdqnrand": "tab:orange",
    "bsdqnrandriskaverse": "tab:red",
    "bsdqnadv": "tab:green",
    "bsdqnadvriskaverse": "tab:purple",
}
_PERTURB_TRAINED = ("bsdqnrand", "bsdqnrandriskaverse", "bsdqnadv", "bsdqnadvriskaverse")
_RISK_PAIRS = (("bsdqnrandriskaverse", "bsdqnrand"), ("bsdqnadvriskaverse", "bsdqnadv"))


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


def _ordered_configs(configs: Iterable[str]) -> list[str]:
    """Known configs in CONFIG_ORDER, then any others alphabetically."""
    present = set(configs)
    known = [c for c in CONFIG_ORDER if c in present]
    return known + sorted(present - set(CONFIG_ORDER))


def _finite(x: Any) -> bool:
    return x is not None and isinstance(x, (int, float, np.number)) and math.isfinite(float(x))


def _seed_values(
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
        if not _finite(v):
            continue
        s = r.get(f"{key}_std", 0.0)
        s = float(s) if _finite(s) else 0.0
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


def _curve(by_step: Mapping[int, Mapping[int, tuple[float, float]]]):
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
    grouped = {cond: _seed_values(rows, "catastrophe", cond) for cond in cond_order}
    table: dict[str, dict[str, dict[str, Any]]] = {}
    for cfg in _ordered_configs(r["config"] for r in rows):
        for cond in cond_order:
            by_step = grouped[cond].get(cfg)
            if not by_step:
                continue
            steps, mean, _, _ = _curve(by_step)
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
    configs = _ordered_configs(table)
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


# --------------------------------------------------------------------------- figures


def _fmt_steps(x: float, _pos: Any = None) -> str:
    ax = abs(x)
    if ax >= 1e6:
        return f"{x / 1e6:g}M"
    if ax >= 1e3:
        return f"{x / 1e3:g}k"
    return f"{x:g}"


def _save(fig: Figure, path: str | os.PathLike, dpi: int = 100) -> str:
    path = os.fspath(path)
    parent = os.path.dirname(path)
    if parent:
        os.makedirs(parent, exist_ok=True)
    fig.savefig(path, dpi=dpi, format="png")
    return path


def _plot_band(ax, steps, mean, band, *, label, color, linestyle="-"):
    ax.plot(steps, mean, label=label, color=color, linestyle=linestyle, lw=1.8,
            marker="o" if len(steps) <= 12 else None, ms=3.5)
    ax.fill_between(steps, mean - band, mean + band, color=color, alpha=0.18, lw=0)


def _draw_xi(ax, xi: int | None, label: bool) -> None:
    if xi is not None:
        ax.axvline(xi, color="blue", lw=1.4, label="ξ (perturbations start)" if label else None)


def plot_learning_curves(
    rows: Iterable[Mapping[str, Any]],
    condition: str,
    path: str | os.PathLike,
    *,
    xi: int | None,
    title: str | None = None,
) -> str:
    """Learning curves under one test condition, like the paper's Figs. 3-5.

    Three subplots (total progress, pure progress, catastrophe reward per
    episode) over training steps; one line per config (seed mean) with a band
    of +-1 std across seeds, or the episode std where a step has one seed.
    A blue vertical line marks ``xi``, the step perturbations start in training.
    The PNG is 1400 x 420 px.

    Args:
      rows: curve rows (see module docstring); only ``condition`` rows are used.
      condition: ``"none"``, ``"random"`` or ``"adversarial"``.
      path: output PNG.
      xi: training step of the first perturbation, or None for no line.
      title: figure title; defaults to the condition name.

    Returns:
      The path written.

    Raises:
      ValueError: if no row has this condition.
    """
    rows = [r for r in rows if r["condition"] == condition]
    if not rows:
        raise ValueError(f"no rows with condition {condition!r}")
    fig = Figure(figsize=(14, 4.2))
    axes = fig.subplots(1, 3)
    configs = _ordered_configs(r["config"] for r in rows)
    for j, (ax, metric) in enumerate(zip(axes, METRICS)):
        grouped = _seed_values(rows, metric)
        for k, cfg in enumerate(configs):
            if cfg not in grouped:
                continue
            steps, mean, band, _ = _curve(grouped[cfg])
            color = _CONFIG_COLORS.get(cfg, f"C{k % 10}")
            _plot_band(ax, steps, mean, band, label=cfg, color=color)
        _draw_xi(ax, xi, label=(j == 0))
        ax.set_title(METRIC_LABELS[metric], fontsize=11)
        ax.set_xlabel("training steps")
        ax.xaxis.set_major_formatter(FuncFormatter(_fmt_steps))
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    for ax in axes[1:]:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9, frameon=False)
    fig.suptitle(title or f"Testing under: {CONDITION_LABELS.get(condition, condition)}", fontsize=12)
    fig.subplots_adjust(left=0.05, right=0.99, top=0.86, bottom=0.21, wspace=0.22)
    return _save(fig, path)


def plot_all_curves(
    rows: Iterable[Mapping[str, Any]], out_dir: str | os.PathLike, *, xi: int | None
) -> list[str]:
    """Write ``curves_{none,random,adversarial}.png`` in ``out_dir``.

    Args:
      rows: curve rows (see module docstring).
      out_dir: output folder, created if needed.
      xi: training step of the first perturbation (blue line), or None.

    Returns:
      The paths written, in CONDITION_ORDER; conditions without rows are skipped.
    """
    rows = list(rows)
    present = {r["condition"] for r in rows}
    paths = []
    for cond in CONDITION_ORDER:
        if cond in present:
            p = os.path.join(os.fspath(out_dir), f"curves_{cond}.png")
            paths.append(plot_learning_curves(rows, cond, p, xi=xi))
    return paths


def plot_td_credit(
    rows: Iterable[Mapping[str, Any]],
    path: str | os.PathLike,
    *,
    condition: str | None = None,
    xi: int | None = None,
) -> str | None:
    """Cumulative temporal value differences TD_P and TD_A over training (appendix).

    TD_P / TD_A (eqs. vdiff_pro / vdiff_adv) are the per-episode sums of
    ``V(s_{i+1}) - V(s_i)`` over protagonist / adversary steps. Two subplots,
    one line per config that has ``td_p``/``td_a`` rows (seed mean, band as in
    ``plot_learning_curves``).

    Args:
      rows: curve rows; only rows with finite ``td_p`` or ``td_a`` are used.
      path: output PNG (1200 x 420 px).
      condition: test condition to plot; default ``"adversarial"`` if it has
        TD rows, else the first condition in CONDITION_ORDER that has them.
      xi: optional training step for a blue vertical line.

    Returns:
      The path written, or None (nothing written) if no row has TD values.
    """
    td_rows = [r for r in rows if _finite(r.get("td_p")) or _finite(r.get("td_a"))]
    if condition is None:
        conds = {r["condition"] for r in td_rows}
        order = ["adversarial"] + [c for c in CONDITION_ORDER if c != "adversarial"]
        condition = next((c for c in order if c in conds), sorted(conds)[0] if conds else None)
    td_rows = [r for r in td_rows if r["condition"] == condition]
    if not td_rows:
        return None
    fig = Figure(figsize=(12, 4.2))
    axes = fig.subplots(1, 2)
    configs = _ordered_configs(r["config"] for r in td_rows)
    for j, (ax, key, name) in enumerate(
        zip(axes, ("td_p", "td_a"), ("TD_P (protagonist)", "TD_A (adversary)"))
    ):
        grouped = _seed_values(td_rows, key)
        for k, cfg in enumerate(configs):
            if cfg in grouped:
                steps, mean, band, _ = _curve(grouped[cfg])
                _plot_band(ax, steps, mean, band, label=cfg,
                           color=_CONFIG_COLORS.get(cfg, f"C{k % 10}"))
        ax.axhline(0.0, color="black", lw=0.8, alpha=0.6)
        _draw_xi(ax, xi, label=(j == 0))
        ax.set_title(f"{name} per episode", fontsize=11)
        ax.set_xlabel("training steps")
        ax.xaxis.set_major_formatter(FuncFormatter(_fmt_steps))
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=9)
    fig.suptitle(
        "Cumulative temporal value difference, testing under: "
        f"{CONDITION_LABELS.get(condition, condition)}", fontsize=12)
    fig.subplots_adjust(left=0.06, right=0.99, top=0.86, bottom=0.13, wspace=0.2)
    return _save(fig, path)


def _panel_indices(t: int, max_panels: int) -> np.ndarray:
    """Up to ``max_panels`` evenly spaced frame indices in ``[0, t)``, first and last included."""
    if t <= max_panels:
        return np.arange(t)
    return np.unique(np.round(np.linspace(0, t - 1, max_panels)).astype(np.int64))


def _as_frames(frames: Any, name: str) -> np.ndarray:
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.shape[0] == 0:
        raise ValueError(f"{name} must have shape [T, H, W, 3] with T >= 1, got {frames.shape}")
    if frames.dtype != np.uint8:
        if np.issubdtype(frames.dtype, np.floating):
            frames = np.clip(np.round(frames * 255.0), 0, 255).astype(np.uint8)
        else:
            frames = np.clip(frames, 0, 255).astype(np.uint8)
    return frames


def _row_titles(titles: Sequence[str] | None, t: int, idx: np.ndarray) -> list[str]:
    if titles is None:
        return [""] * len(idx)
    titles = list(titles)
    if len(titles) == t:
        return [str(titles[i]) for i in idx]
    if len(titles) == len(idx):
        return [str(s) for s in titles]
    raise ValueError(
        f"panel titles must have one entry per frame ({t}) or per panel ({len(idx)}), got {len(titles)}"
    )


def save_filmstrip_figure(
    top_frames: Any,
    bottom_frames: Any,
    path: str | os.PathLike,
    *,
    top_label: str = "trained adversary",
    bottom_label: str = "random perturbation",
    panel_titles: Any = None,
    max_panels: int = 8,
) -> str:
    """Two rows of rollout frames, like the paper's Fig. 6.

    Each row shows up to ``max_panels`` evenly spaced frames of its rollout
    (first and last included), labelled on the left.

    Args:
      top_frames: RGB frames ``[T1, H, W, 3]``, uint8 (floats in [0, 1] are
        scaled to uint8).
      bottom_frames: RGB frames ``[T2, H, W', 3]``, same conventions.
      path: output PNG.
      top_label: label of the top row.
      bottom_label: label of the bottom row.
      panel_titles: None; or a sequence of strings used for both rows; or a
        pair ``(top_titles, bottom_titles)`` (either may be None). Each
        sequence has one entry per frame (subsampled with the frames) or one
        per shown panel, e.g. ``"t=40 A"`` where the adversary acted.
      max_panels: most panels per row.

    Returns:
      The path written.
    """
    top = _as_frames(top_frames, "top_frames")
    bot = _as_frames(bottom_frames, "bottom_frames")
    idx_top = _panel_indices(top.shape[0], max_panels)
    idx_bot = _panel_indices(bot.shape[0], max_panels)
    if panel_titles is None:
        t_titles, b_titles = None, None
    elif len(panel_titles) == 2 and not isinstance(panel_titles[0], str) and (
        panel_titles[0] is None or isinstance(panel_titles[0], (list, tuple, np.ndarray))
    ):
        t_titles, b_titles = panel_titles
    else:
        t_titles = b_titles = panel_titles
    titles = (
        _row_titles(t_titles, top.shape[0], idx_top),
        _row_titles(b_titles, bot.shape[0], idx_bot),
    )
    ncols = max(len(idx_top), len(idx_bot))
    aspect = max(top.shape[1] / top.shape[2], bot.shape[1] / bot.shape[2])
    panel_w = 1.7
    has_titles = any(any(t) for t in titles)
    fig = Figure(figsize=(0.5 + panel_w * ncols, 2 * (panel_w * aspect + (0.3 if has_titles else 0.1)) + 0.1))
    axes = np.atleast_2d(fig.subplots(2, ncols, squeeze=False))
    for r, (frames, idx, label, ttl) in enumerate(
        ((top, idx_top, top_label, titles[0]), (bot, idx_bot, bottom_label, titles[1]))
    ):
        for c in range(ncols):
            ax = axes[r, c]
            ax.set_xticks([])
            ax.set_yticks([])
            if c >= len(idx):
                ax.set_axis_off()
                continue
            ax.imshow(frames[idx[c]], interpolation="nearest")
            if ttl[c]:
                ax.set_title(ttl[c], fontsize=9)
            if c == 0:
                ax.set_ylabel(label, fontsize=10)
    fig.subplots_adjust(left=0.5 / (0.5 + panel_w * ncols) + 0.005, right=0.995,
                        top=0.93 if has_titles else 0.98, bottom=0.02,
                        wspace=0.04, hspace=0.18 if has_titles else 0.05)
    return _save(fig, path)


# --------------------------------------------------------------------------- claims


def _best(table: Mapping, cfg: str, cond: str) -> float | None:
    e = table.get(cfg, {}).get(cond)
    return None if e is None else float(e["best"])


def _majority(wins: int, total: int) -> bool:
    return wins * 2 > total


def _pairwise_claim(table: Mapping, pairs: Sequence[tuple[str, str, str]], claim: str) -> dict:
    """A claim that ``better`` beats ``worse`` (strictly) under ``cond`` for most ``pairs``."""
    parts, wins, total, missing = [], 0, 0, []
    for better, worse, cond in pairs:
        a, b = _best(table, better, cond), _best(table, worse, cond)
        if a is None or b is None:
            name = f"{better if a is None else worse}/{cond}"
            if name not in missing:
                missing.append(name)
            continue
        ok = a > b
        total += 1
        wins += ok
        parts.append(f"{cond}: {better} {a:.2f} {'>' if ok else '<='} {worse} {b:.2f}")
    ev = f"{wins}/{total} comparisons: " + "; ".join(parts) if total else "needed configs missing"
    if missing:
        ev += f" (missing: {', '.join(missing)})"
    return {"claim": claim, "holds": _majority(wins, total) if total else None, "evidence": ev}


def summarize_claims(table: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> list[dict[str, Any]]:
    """Check the paper's four robustness claims against a Table 1.

    Comparisons use "best" catastrophe reward (higher is better). Claims (a)-(c)
    hold when strictly more than half of the available comparisons agree; (d)
    when bsdqnadvriskaverse is at least as good as every other config.

      (a) adversarial perturbation is stronger than random: adversarial < random
          for most configs.
      (b) training with perturbation improves robustness: bsdqnrand, bsdqnadv and
          their risk-averse variants beat bsdqn under random and adversarial tests.
      (c) the risk terms improve robustness: bsdqnrandriskaverse > bsdqnrand and
          bsdqnadvriskaverse > bsdqnadv under random and adversarial tests.
      (d) bsdqnadvriskaverse has the best catastrophe reward under adversarial attack.

    Args:
      table: output of ``table1``.

    Returns:
      Four dicts ``{"claim": str, "holds": bool | None, "evidence": str}``;
      ``holds`` is None when the configs a claim needs are missing.
    """
    claims = []

    # (a)
    parts, wins = [], 0
    for cfg in _ordered_configs(table):
        adv, rnd = _best(table, cfg, "adversarial"), _best(table, cfg, "random")
        if adv is None or rnd is None:
            continue
        ok = adv < rnd
        wins += ok
        parts.append(f"{cfg}: adv {adv:.2f} {'<' if ok else '>='} random {rnd:.2f}")
    total = len(parts)
    claims.append({
        "claim": "(a) Adversarial perturbation is stronger than random perturbation "
                 "(adversarial catastrophe < random catastrophe for most configs).",
        "holds": _majority(wins, total) if total else None,
        "evidence": (f"{wins}/{total} configs: " + "; ".join(parts)) if total
        else "no config has both random and adversarial results",
    })

    # (b)
    pairs = [(cfg, "bsdqn", cond) for cond in ("random", "adversarial") for cfg in _PERTURB_TRAINED]
    claims.append(_pairwise_claim(
        table, pairs,
        "(b) Training with perturbation improves robustness (bsdqnrand, bsdqnadv and "
        "their risk-averse variants beat bsdqn under random and adversarial tests)."))

    # (c)
    pairs = [(risk, plain, cond) for risk, plain in _RISK_PAIRS for cond in ("random", "adversarial")]
    claims.append(_pairwise_claim(
        table, pairs,
        "(c) The risk terms improve robustness (bsdqnrandriskaverse > bsdqnrand, "
        "bsdqnadvriskaverse > bsdqnadv under random and adversarial tests)."))

    # (d)
    target = _best(table, "bsdqnadvriskaverse", "adversarial")
    others = {c: _best(table, c, "adversarial") for c in _ordered_configs(table)
              if c != "bsdqnadvriskaverse" and _best(table, c, "adversarial") is not None}
    if target is None or not others:
        holds, ev = None, "bsdqnadvriskaverse or every other config lacks adversarial results"
    else:
        best_other = max(others, key=others.get)
        holds = target >= others[best_other]
        ev = (f"bsdqnadvriskaverse {target:.2f} vs best other {best_other} "
              f"{others[best_other]:.2f} (" +
              ", ".join(f"{c} {v:.2f}" for c, v in others.items()) + ")")
    claims.append({
        "claim": "(d) bsdqnadvriskaverse has the best catastrophe reward under adversarial attack.",
        "holds": holds,
        "evidence": ev,
    })
    return claims


# --------------------------------------------------------------------------- index


def _holds_word(h: bool | None) -> str:
    return {True: "holds", False: "does not hold", None: "unknown"}[h]


def _fmt_wall(v: Any) -> str:
    if not _finite(v):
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
      claims: output of ``summarize_claims``.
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


_TRAINING_PANELS = (
    ("episode_return", "training return per episode (eq. 1)"),
    ("total_progress", "total progress per episode (eq. 2)"),
    ("catastrophe", "catastrophe reward per episode"),
    ("protagonist_loss", "protagonist TD loss"),
)


def plot_training_curves(
    metrics_rows: Iterable[Mapping[str, Any]], path: str | os.PathLike, *, xi: int | None = None
) -> str:
    """The learning curve of one training run, from its ``metrics.jsonl`` rows.

    Four subplots over env steps (training-time episode return, total
    progress, catastrophe reward per episode and the protagonist's TD loss),
    one line per seed with the seed mean in black, and a blue line at ``xi``.

    Args:
      metrics_rows: rows written by :mod:`rararl_jax.runner` (keys ``seed``,
        ``step`` and the panel metrics).
      path: output PNG.
      xi: step perturbations start, or None.

    Returns:
      The path written.
    """
    rows = list(metrics_rows)
    seeds = sorted({r["seed"] for r in rows})
    fig = Figure(figsize=(14, 3.6))
    axes = fig.subplots(1, len(_TRAINING_PANELS))
    for ax, (key, label) in zip(axes, _TRAINING_PANELS):
        per_seed = []
        for k, seed in enumerate(seeds):
            pts = sorted((r["step"], r.get(key)) for r in rows if r["seed"] == seed)
            steps = np.array([p[0] for p in pts], float)
            vals = np.array([np.nan if p[1] is None else p[1] for p in pts], float)
            per_seed.append((steps, vals))
            ax.plot(steps, vals, color=f"C{k % 10}", lw=1.0, alpha=0.55 if len(seeds) > 1 else 1.0,
                    label=f"seed {seed}" if len(seeds) <= 8 else None)
        if len(seeds) > 1 and per_seed and all(len(s[0]) == len(per_seed[0][0]) for s in per_seed):
            stacked = np.stack([v for _, v in per_seed])
            finite = np.isfinite(stacked)
            mean = np.where(finite.any(0), np.where(finite, stacked, 0).sum(0)
                            / np.maximum(finite.sum(0), 1), np.nan)
            ax.plot(per_seed[0][0], mean, color="black", lw=2.0, label="mean")
        _draw_xi(ax, xi, label=False)
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("env steps")
        ax.xaxis.set_major_formatter(FuncFormatter(_fmt_steps))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, frameon=False)
    name = rows[0].get("config", "") if rows else ""
    fig.suptitle(f"training: {name}", fontsize=11)
    fig.subplots_adjust(left=0.05, right=0.99, top=0.84, bottom=0.17, wspace=0.25)
    return _save(fig, path)
