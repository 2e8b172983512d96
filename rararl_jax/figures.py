"""Figures: the rollout frame strips of the paper's Fig. 6, and (re-exported) the curves.

The curves (Figs. 3-5, the appendix's TD credit, ``training.png``) are drawn by
:mod:`rararl_jax.curves` and importable from here too (``figures.plot_run``,
``figures.plot_all_curves``, ...). Figures are drawn on
``matplotlib.figure.Figure`` objects saved through the Agg canvas, never
through ``pyplot``. Which episode Fig. 6 shows is chosen by
:mod:`rararl_jax.filmstrip`.
"""

from __future__ import annotations

import os
import textwrap
from typing import Any, Sequence

import numpy as np
from matplotlib.figure import Figure

from rararl_jax.curves import (  # noqa: F401 (re-exported: the curves were drawn here before rararl_jax.curves)
    SYMLOG_LINTHRESH, TURN_SHARE, learning_curves_figure, plot_all_curves, plot_learning_curves, plot_run,
    plot_td_credit, plot_training_curves, save_png, symlog_axis, training_figure, turn_shares,
)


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
    caption: str = "",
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
      caption: text printed under the two rows (wrapped to the figure's
        width); none when empty, and the figure is then as without it.

    Returns:
      The path written.
    """
    top = _as_frames(top_frames, "top_frames")
    bot = _as_frames(bottom_frames, "bottom_frames")
    idx = (_panel_indices(top.shape[0], max_panels), _panel_indices(bot.shape[0], max_panels))
    t_titles, b_titles = _split_titles(panel_titles)
    titles = (_row_titles(t_titles, top.shape[0], idx[0]), _row_titles(b_titles, bot.shape[0], idx[1]))
    ncols = max(len(idx[0]), len(idx[1]))
    aspect = max(top.shape[1] / top.shape[2], bot.shape[1] / bot.shape[2])
    panel_w = 1.7
    has_titles = any(any(t) for t in titles)
    width = 0.5 + panel_w * ncols
    height = 2 * (panel_w * aspect + (0.3 if has_titles else 0.1)) + 0.1
    # The caption: wrapped to the width at 9 pt, in a band of cap_h inches added under the rows.
    cap_lines = [line for para in caption.splitlines()
                 for line in (textwrap.wrap(para, max(40, int(width * 13))) or [""])] if caption.strip() else []
    cap_h = 0.17 * len(cap_lines) + 0.08 if cap_lines else 0.0
    fig = Figure(figsize=(width, height + cap_h))
    axes = np.atleast_2d(fig.subplots(2, ncols, squeeze=False))
    for r, (frames, label) in enumerate(((top, top_label), (bot, bottom_label))):
        for c in range(ncols):
            ax = axes[r, c]
            ax.set_xticks([])
            ax.set_yticks([])
            if c >= len(idx[r]):
                ax.set_axis_off()
                continue
            ax.imshow(frames[idx[r][c]], interpolation="nearest")
            if titles[r][c]:
                ax.set_title(titles[r][c], fontsize=9)
            if c == 0:
                ax.set_ylabel(label, fontsize=10)
    upper, lower = (0.93 if has_titles else 0.98), 0.02
    if cap_lines:  # the same margins in inches as without a caption, the caption's band under them
        total = height + cap_h
        upper, lower = 1.0 - (1.0 - upper) * height / total, (lower * height + cap_h) / total
        fig.text(0.5, 0.04 / total, "\n".join(cap_lines), ha="center", va="bottom", fontsize=9, linespacing=1.25)
    fig.subplots_adjust(left=0.5 / (0.5 + panel_w * ncols) + 0.005, right=0.995,
                        top=upper, bottom=lower,
                        wspace=0.04, hspace=0.18 if has_titles else 0.05)
    return save_png(fig, path)


def _split_titles(panel_titles: Any) -> tuple[Any, Any]:
    """(top titles, bottom titles) of :func:`save_filmstrip_figure`'s ``panel_titles``."""
    if panel_titles is None:
        return None, None
    if len(panel_titles) == 2 and not isinstance(panel_titles[0], str) and (
        panel_titles[0] is None or isinstance(panel_titles[0], (list, tuple, np.ndarray))
    ):
        return tuple(panel_titles)
    return panel_titles, panel_titles


def save_filmstrip(frames: Any, path: str | os.PathLike, num_panels: int = 8, scale: int = 2) -> str:
    """Write ``num_panels`` evenly spaced frames side by side as one PNG (no labels).

    Args:
      frames: uint8 [T, H, W, 3] (e.g. :class:`rararl_jax.evaluate.Recording` frames of one episode).
      path: output file.
      num_panels: panels in the strip.
      scale: nearest-neighbour upscaling factor.

    Returns:
      The path written.
    """
    from PIL import Image

    frames = _as_frames(frames, "frames")
    idx = np.linspace(0, len(frames) - 1, num_panels).round().astype(int)
    strip = np.concatenate([np.pad(frames[i], ((2, 2), (2, 2), (0, 0))) for i in idx], axis=1)
    img = Image.fromarray(strip)
    img.resize((img.width * scale, img.height * scale), Image.NEAREST).save(os.fspath(path))
    return os.fspath(path)


__all__ = ["SYMLOG_LINTHRESH", "TURN_SHARE", "learning_curves_figure", "plot_all_curves", "plot_learning_curves",
           "plot_run", "plot_td_credit", "plot_training_curves", "save_filmstrip", "save_filmstrip_figure",
           "symlog_axis", "training_figure", "turn_shares"]
