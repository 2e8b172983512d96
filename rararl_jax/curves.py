"""Curves from evaluation and training rows: the paper's Figs. 3-5, the appendix's TD credit, ``training.png``.

Figures are drawn on ``matplotlib.figure.Figure`` objects saved through the Agg
canvas, never through ``pyplot``, so importing this module leaves the user's
matplotlib backend alone and no global figure state accumulates. Rows are the
curve rows of :mod:`rararl_jax.rows` and the metrics rows of
:mod:`rararl_jax.runner`. The frame strips (Fig. 6) are in :mod:`rararl_jax.figures`,
which re-exports everything public here.
"""

from __future__ import annotations

import math
import os
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, SymmetricalLogLocator

from rararl_jax.names import CONDITION_LABELS, CONDITION_ORDER, CONFIG_COLORS, METRIC_LABELS, METRICS, ordered_configs
from rararl_jax.rows import curve, is_finite, seed_values
from rararl_jax.rundir import RunDir


def _fmt_steps(x: float, _pos: Any = None) -> str:
    ax = abs(x)
    if ax >= 1e6:
        return f"{x / 1e6:g}M"
    if ax >= 1e3:
        return f"{x / 1e3:g}k"
    return f"{x:g}"


def save_png(fig: Figure, path: str | os.PathLike, dpi: int = 100) -> str:
    """Save ``fig`` as a PNG at ``path`` (parent folders created) through its Agg canvas; the path."""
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


SYMLOG_LINTHRESH = 1.0
"""Catastrophe-reward axes are linear in [-1, 1] and logarithmic beyond, so that an early
-1000 per episode (a driver grinding along the wall) and a late -1 are both readable."""


def symlog_axis(ax) -> None:
    """Put ``ax``'s y axis on the symlog scale of catastrophe rewards, after its data are drawn.

    The axis reaches from just below the lowest value drawn (and at least -1) to just above 0,
    with ticks at 0, -1, -10, -100, ..., so that even a short curve has labelled ticks.
    """
    ax.set_yscale("symlog", linthresh=SYMLOG_LINTHRESH)
    lo, hi = ax.dataLim.y0, ax.dataLim.y1
    if ax.has_data() and np.isfinite(lo) and np.isfinite(hi):
        decade = 10.0 ** math.floor(math.log10(max(-lo, SYMLOG_LINTHRESH)))
        top = max(1.3 * hi, 0.05 * SYMLOG_LINTHRESH)
        ax.set_ylim(1.3 * min(lo, -decade), top)
    ax.yaxis.set_major_locator(SymmetricalLogLocator(linthresh=SYMLOG_LINTHRESH, base=10))
    ax.yaxis.set_minor_locator(SymmetricalLogLocator(linthresh=SYMLOG_LINTHRESH, base=10, subs=range(2, 10)))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos=None: f"{v:g}"))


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
    episode, the last on a symlog axis: :func:`symlog_axis`) over training
    steps; one line per config (seed mean) with a band of +-1 std across
    seeds, or the episode std where a step has one seed.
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
    return save_png(learning_curves_figure(rows, condition, xi=xi, title=title), path)


def learning_curves_figure(rows: Iterable[Mapping[str, Any]], condition: str, *, xi: int | None,
                           title: str | None = None) -> Figure:
    """The figure of :func:`plot_learning_curves` (its arguments), not yet saved."""
    rows = [r for r in rows if r["condition"] == condition]
    if not rows:
        raise ValueError(f"no rows with condition {condition!r}")
    fig = Figure(figsize=(14, 4.2))
    axes = fig.subplots(1, 3)
    configs = ordered_configs(r["config"] for r in rows)
    for j, (ax, metric) in enumerate(zip(axes, METRICS)):
        grouped = seed_values(rows, metric)
        for k, cfg in enumerate(configs):
            if cfg not in grouped:
                continue
            steps, mean, band, _ = curve(grouped[cfg])
            color = CONFIG_COLORS.get(cfg, f"C{k % 10}")
            _plot_band(ax, steps, mean, band, label=cfg, color=color)
        _draw_xi(ax, xi, label=(j == 0))
        if metric == "catastrophe":
            symlog_axis(ax)
        ax.set_title(METRIC_LABELS[metric] + (" (symlog)" if metric == "catastrophe" else ""), fontsize=11)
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
    return fig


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

    TD_P / TD_A (``vdiff_pro`` / ``vdiff_adv``) are the per-episode sums of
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
    td_rows = [r for r in rows if is_finite(r.get("td_p")) or is_finite(r.get("td_a"))]
    if condition is None:
        conds = {r["condition"] for r in td_rows}
        order = ["adversarial"] + [c for c in CONDITION_ORDER if c != "adversarial"]
        condition = next((c for c in order if c in conds), sorted(conds)[0] if conds else None)
    td_rows = [r for r in td_rows if r["condition"] == condition]
    if not td_rows:
        return None
    fig = Figure(figsize=(12, 4.2))
    axes = fig.subplots(1, 2)
    configs = ordered_configs(r["config"] for r in td_rows)
    for j, (ax, key, name) in enumerate(
        zip(axes, ("td_p", "td_a"), ("TD_P (protagonist)", "TD_A (adversary)"))
    ):
        grouped = seed_values(td_rows, key)
        for k, cfg in enumerate(configs):
            if cfg in grouped:
                steps, mean, band, _ = curve(grouped[cfg])
                _plot_band(ax, steps, mean, band, label=cfg,
                           color=CONFIG_COLORS.get(cfg, f"C{k % 10}"))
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
    return save_png(fig, path)


_TRAINING_PANELS = (
    ("episode_return", "training return per episode (eq. 1)"),
    ("total_progress", "total progress per episode (eq. 2)"),
    ("catastrophe", "catastrophe reward per episode (symlog)"),
    ("protagonist_loss", "protagonist TD loss"),
)
_ADVERSARY_LOSS_PANEL = ("adversary_loss", "adversary TD loss")
TURN_SHARE = "turn_share"
"""Pseudo-metric of training.png: the perturber's share of the env steps of each chunk."""


def _learns_adversary(rows: Sequence[Mapping[str, Any]]) -> bool:
    return any(is_finite(r.get("adversary_loss")) or (r.get("adversary_updates") or 0) > 0 for r in rows)


def _perturber(rows: Sequence[Mapping[str, Any]]) -> str | None:
    """``"adversary"`` or ``"random"``: who took the perturbation turns in these rows (None: nobody)."""
    for name in ("adversary", "random"):
        if any((r.get(f"{name}_steps") or 0) > 0 for r in rows):
            return name
    return None


def turn_shares(rows: Sequence[Mapping[str, Any]], actor: str) -> tuple[np.ndarray, np.ndarray]:
    """(steps, share): ``actor``'s share of each chunk's env steps, from one seed's cumulative counters.

    Args:
      rows: one seed's metrics rows (``step`` and ``{actor}_steps``, both cumulative env steps).
      actor: ``"adversary"``, ``"random"`` or ``"protagonist"``.

    Returns:
      Chunk end steps [C] and the share of that chunk's env steps that ``actor`` took [C]
      (after xi about n / (m + n), 1/11 with the paper's Xi).
    """
    pts = sorted((r["step"], r.get(f"{actor}_steps") or 0) for r in rows)
    steps = np.array([p[0] for p in pts], float)
    taken = np.array([p[1] for p in pts], float)
    d_steps = np.diff(steps, prepend=0.0)
    return steps, np.where(d_steps > 0, np.diff(taken, prepend=0.0) / np.where(d_steps > 0, d_steps, 1), np.nan)


def training_figure(metrics_rows: Iterable[Mapping[str, Any]], *, xi: int | None = None,
                    adversary: bool | None = None, perturber: str | None = None,
                    expected_share: float | None = None) -> Figure:
    """The figure of :func:`plot_training_curves` (its arguments), not yet saved."""
    rows = list(metrics_rows)
    seeds = sorted({r["seed"] for r in rows})
    adversary = _learns_adversary(rows) if adversary is None else adversary
    perturber = _perturber(rows) if perturber is None else perturber
    panels = list(_TRAINING_PANELS)
    if adversary:
        panels.append(_ADVERSARY_LOSS_PANEL)
    if perturber is not None:
        who = "adversary" if perturber == "adversary" else "random perturbation"
        panels.append((TURN_SHARE, f"{who}'s share of turns"))
    ncols = min(len(panels), 4 if len(panels) <= 4 else 3)
    nrows = math.ceil(len(panels) / ncols)
    fig = Figure(figsize=(14, 3.6 * nrows))
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).reshape(-1)
    for ax in axes[len(panels):]:
        ax.set_axis_off()
    last = max((r["step"] for r in rows), default=0)
    for ax, (key, label) in zip(axes, panels):
        per_seed = []
        for k, seed in enumerate(seeds):
            mine = [r for r in rows if r["seed"] == seed]
            if key == TURN_SHARE:
                steps, vals = turn_shares(mine, perturber)
            else:
                pts = sorted((r["step"], r.get(key)) for r in mine)
                steps = np.array([p[0] for p in pts], float)
                vals = np.array([np.nan if p[1] is None else p[1] for p in pts], float)
            per_seed.append((steps, vals))
            ax.plot(steps, vals, color=f"C{k % 10}", lw=1.0, alpha=0.55 if len(seeds) > 1 else 1.0,
                    label=f"seed {seed}" if len(seeds) <= 8 else None,
                    marker="o" if len(steps) <= 12 else None, ms=3)
        if len(seeds) > 1 and per_seed and all(len(s[0]) == len(per_seed[0][0]) for s in per_seed):
            stacked = np.stack([v for _, v in per_seed])
            finite = np.isfinite(stacked)
            mean = np.where(finite.any(0), np.where(finite, stacked, 0).sum(0)
                            / np.maximum(finite.sum(0), 1), np.nan)
            ax.plot(per_seed[0][0], mean, color="black", lw=2.0, label="mean")
        if key == "catastrophe":
            symlog_axis(ax)
        if key == TURN_SHARE:
            ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos=None: f"{v:.0%}"))
            if expected_share is not None:
                ax.axhline(expected_share, color="gray", ls="--", lw=1.0, label="n / (m + n)")
        _draw_xi(ax, xi, label=False)
        if last > 0:
            ax.set_xlim(0, 1.02 * last)  # every panel on one step axis (the adversary's losses start at xi)
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("env steps")
        ax.xaxis.set_major_formatter(FuncFormatter(_fmt_steps))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, frameon=False)
    name = rows[0].get("config", "") if rows else ""
    fig.suptitle(f"training: {name}", fontsize=11)
    fig.subplots_adjust(left=0.05, right=0.99, top=1 - 0.16 / nrows, bottom=0.17 / nrows, wspace=0.25,
                        hspace=0.45)
    return fig


def plot_training_curves(
    metrics_rows: Iterable[Mapping[str, Any]], path: str | os.PathLike, *, xi: int | None = None,
    adversary: bool | None = None, perturber: str | None = None, expected_share: float | None = None,
) -> str:
    """The learning curve of one training run, from its ``metrics.jsonl`` rows.

    Subplots over env steps: training-time episode return, total progress,
    catastrophe reward per episode (symlog: :func:`symlog_axis`) and the
    protagonist's TD loss; with a learned adversary also its TD loss, and with
    perturbation turns the perturber's share of each chunk's steps
    (:func:`turn_shares`). One line per seed with the seed mean in black, and a
    blue line at ``xi``.

    Args:
      metrics_rows: rows of a run's metrics.jsonl (keys ``seed``,
        ``step`` and the panel metrics).
      path: output PNG.
      xi: step perturbations start, or None.
      adversary: whether to draw the adversary's TD loss (None: where the rows have one).
      perturber: ``"adversary"`` or ``"random"``, whose turn share to draw (None: whoever
        took turns in the rows; no panel if nobody did).
      expected_share: the schedule's n / (m + n), drawn as a dashed line on the share panel.

    Returns:
      The path written.
    """
    return save_png(training_figure(metrics_rows, xi=xi, adversary=adversary, perturber=perturber,
                                 expected_share=expected_share), path)


def plot_run(run_dir: str | os.PathLike) -> str:
    """Draw a run directory's ``training.png`` from its metrics (:func:`plot_training_curves`)."""
    run = RunDir(run_dir)
    config = run.config()
    sched = config.schedule
    perturber = sched.perturbation if config.perturbs else None
    return plot_training_curves(run.read_metrics(), run.training_png, xi=sched.xi if config.perturbs else None,
                                adversary=config.learns_adversary, perturber=perturber,
                                expected_share=sched.n / (sched.m + sched.n) if perturber else None)


__all__ = ["SYMLOG_LINTHRESH", "TURN_SHARE", "learning_curves_figure", "plot_all_curves", "plot_learning_curves",
           "plot_run", "plot_td_credit", "plot_training_curves", "save_png", "symlog_axis", "training_figure",
           "turn_shares"]
