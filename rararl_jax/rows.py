"""Curve rows: the evaluation's per-snapshot results, written, read and grouped (DESIGN.md sec. 6).

Pure NumPy; no JAX. A *curve row* is one (config, seed, snapshot step, test
condition), as written by the evaluator::

    {"config": str, "seed": int, "step": int, "condition": str (names.CONDITION_ORDER),
     "total_progress": float, "pure_progress": float, "catastrophe": float,
     "crashed": float (optional), "total_progress_std": float, "pure_progress_std": float,
     "catastrophe_std": float, "episodes": int, "td_p": float (optional), "td_a": float (optional)}

The metrics are per-episode means over the evaluation episodes of that snapshot
(``*_std`` their std over episodes); ``crashed`` is the share of those episodes
with a catastrophe step; ``td_p`` / ``td_a`` are the appendix's cumulative
temporal value differences TD_P / TD_A (``vdiff_pro`` / ``vdiff_adv``). The
scripted limit driver, a fixed reference, has rows with ``config`` =
``names.REFERENCE_ROW`` and one step (0) and seed (0).

Every table and figure reads these rows: Table 1 (:mod:`rararl_jax.report`), the
paper's beside it (:mod:`rararl_jax.paper_table`), the powered table
(:mod:`rararl_jax.power`), the claims (:mod:`rararl_jax.claims`) and the curves
(:mod:`rararl_jax.curves`), through the grouping helpers here
(:func:`seed_values`, :func:`curve`, :func:`window_values`).
"""

from __future__ import annotations

import json
import math
import os
from collections import defaultdict
from typing import Any, Iterable, Mapping

import numpy as np


def json_default(obj: Any) -> Any:
    """``json.dump``'s ``default``: NumPy scalars and arrays as plain Python values."""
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
            f.write(json.dumps(dict(row), default=json_default) + "\n")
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


def is_finite(x: Any) -> bool:
    """Whether ``x`` is an int, float or NumPy number and finite (False for None, NaN, strings, ...)."""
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


__all__ = ["curve", "is_finite", "json_default", "load_rows", "save_rows", "seed_values", "window_values"]
