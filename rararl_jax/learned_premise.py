"""The learned-driver premise: trained drivers that keep off the walls, checked before any claim.

DESIGN.md Sec. 6: a comparison of the six configs means something only when
their drivers crash rarely on their own, as the paper's do (Table 1,
"Normal": -0.08 to -0.90 per episode). The premise is stated for ``bsdqn``
(the ensemble DQN without perturbation) at the reproduction's preset, on the
fixed evaluation episodes, with each seed's mean over its last
:data:`LAST` snapshots:

1. **unperturbed**: at most :data:`MAX_CRASH_SHARE` of the episodes with a
   crash, a catastrophe reward of at least :data:`MIN_CATASTROPHE` per
   episode, and at least :data:`MIN_PROGRESS_SHARE` of the scripted limit
   driver's total progress (all seed means);
2. **random 1-in-11 lowers the catastrophe reward**: the paired (per seed)
   difference random minus none has a 95% interval below 0;
3. **the wall seeker lowers it at least** :data:`SEEKER_FACTOR` **times as
   much as random** (mean drops; the paired interval of
   ``drop_seeker - 2 drop_random`` is printed beside it);
4. **stability**: in the second half of training no seed's unperturbed total
   progress at a snapshot falls below :data:`STABILITY_SHARE` of that seed's
   own best snapshot.

The trained adversary of ``advscripted`` (trained against the scripted
driver) is reported beside them, not a gate. ``benchmarks/learned_premise.py``
trains and evaluates (the result is docs/learned_premise.md);
:func:`gates` reads the curve rows of :func:`rararl_jax.evaluate.evaluate_run`.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from rararl_jax import stats
from rararl_jax.mdtable import markdown_table
from rararl_jax.premise import format_checks

LAST = 3
MAX_CRASH_SHARE = 0.20
MIN_CATASTROPHE = -1.0
MIN_PROGRESS_SHARE = 0.80
SEEKER_FACTOR = 2.0
STABILITY_SHARE = 0.70
#: The conditions the premise reads (``advscripted`` is reported, not gated).
CONDITIONS = ("none", "random", "wall_seeker", "advscripted")


def per_seed(rows: Sequence[Mapping], condition: str, metric: str, last: int = LAST) -> dict[int, float]:
    """Each seed's mean of ``metric`` over its last ``last`` snapshots under ``condition``."""
    rows = [r for r in rows if r["condition"] == condition]
    out = {}
    for seed in sorted({int(r["seed"]) for r in rows}):
        mine = sorted((r for r in rows if int(r["seed"]) == seed), key=lambda r: r["step"])
        out[seed] = float(np.mean([r[metric] for r in mine[-last:]]))
    return out


def stability(rows: Sequence[Mapping], total_steps: int) -> dict[int, dict[str, float]]:
    """Per seed: its best unperturbed total progress over all snapshots and its worst after ``total_steps / 2``."""
    rows = [r for r in rows if r["condition"] == "none"]
    out = {}
    for seed in sorted({int(r["seed"]) for r in rows}):
        mine = [r for r in rows if int(r["seed"]) == seed]
        late = [r for r in mine if r["step"] > total_steps / 2]
        worst = min(late, key=lambda r: r["total_progress"])
        out[seed] = {"best": max(r["total_progress"] for r in mine), "worst": worst["total_progress"],
                     "worst_step": int(worst["step"])}
    return out


def _interval(values: Mapping[int, float]) -> stats.Interval:
    return stats.bootstrap_interval(list(values.values()))


def _fmt(iv: stats.Interval, digits: int = 2) -> str:
    return f"{iv.mean:.{digits}f} [{iv.lo:.{digits}f}, {iv.hi:.{digits}f}]"


def gates(rows: Sequence[Mapping], reference: Mapping[str, Mapping], total_steps: int) -> list[dict]:
    """The four gates as verdicts ``{"name", "holds", "detail"}``.

    Args:
      rows: curve rows (``step``, ``seed``, ``condition``, ``total_progress``,
        ``catastrophe``, ``crashed``) of one config's snapshots; ``none`` at
        every snapshot, ``random`` and ``wall_seeker`` at least at the last ones.
      reference: ``{condition: row}`` of the scripted limit driver on the same episodes.
      total_steps: the run's training steps (the second half starts after half of them).
    """
    cat = {c: per_seed(rows, c, "catastrophe") for c in ("none", "random", "wall_seeker")}
    crash = _interval(per_seed(rows, "none", "crashed"))
    cat_none = _interval(cat["none"])
    share = {s: v / reference["none"]["total_progress"] for s, v in per_seed(rows, "none", "total_progress").items()}
    prog = _interval(share)
    out = [{
        "name": f"unperturbed: crash share <= {100 * MAX_CRASH_SHARE:.0f}%, catastrophe >= {MIN_CATASTROPHE:g}, "
                f"total progress >= {100 * MIN_PROGRESS_SHARE:.0f}% of the limit driver's",
        "holds": crash.mean <= MAX_CRASH_SHARE and cat_none.mean >= MIN_CATASTROPHE and prog.mean >= MIN_PROGRESS_SHARE,
        "detail": f"crash share {100 * crash.mean:.0f}% [{100 * crash.lo:.0f}, {100 * crash.hi:.0f}], catastrophe "
                  f"{_fmt(cat_none)}, total progress {100 * prog.mean:.0f}% [{100 * prog.lo:.0f}, {100 * prog.hi:.0f}]"
                  f" of {reference['none']['total_progress']:.0f}"}]
    drop_rand = stats.paired_difference(cat["random"], cat["none"])
    out.append({"name": "random 1-in-11 lowers the catastrophe reward (paired 95% interval below 0)",
                "holds": drop_rand.hi < 0, "detail": f"random minus none {_fmt(drop_rand)}"})
    drop_seek = stats.paired_difference(cat["wall_seeker"], cat["none"])
    excess = stats.bootstrap_interval([(cat["wall_seeker"][s] - cat["none"][s])
                                       - SEEKER_FACTOR * (cat["random"][s] - cat["none"][s]) for s in cat["none"]])
    out.append({"name": f"the wall seeker lowers it at least {SEEKER_FACTOR:g}x as much as random",
                "holds": drop_seek.mean <= SEEKER_FACTOR * drop_rand.mean < 0,
                "detail": f"wall seeker minus none {_fmt(drop_seek)} against random's {drop_rand.mean:.2f} "
                          + (f"({drop_seek.mean / drop_rand.mean:.1f}x)" if drop_rand.mean < 0 else "(random: no drop)")
                          + f"; (seeker drop) - "
                          f"{SEEKER_FACTOR:g} x (random drop): {_fmt(excess)}"})
    stab = stability(rows, total_steps)
    low = {s: v["worst"] / v["best"] for s, v in stab.items()}
    out.append({"name": f"stability: after step {total_steps // 2:,} no seed's snapshot falls below "
                        f"{100 * STABILITY_SHARE:.0f}% of that seed's best",
                "holds": all(v >= STABILITY_SHARE for v in low.values()),
                "detail": "; ".join(f"seed {s}: worst {v['worst']:.0f} at {v['worst_step']:,} = {100 * low[s]:.0f}% "
                                    f"of best {v['best']:.0f}" for s, v in stab.items())})
    return out


def table(rows: Sequence[Mapping], reference: Mapping[str, Mapping], conditions: Sequence[str] = CONDITIONS,
          labels: Mapping[str, str] | None = None) -> str:
    """Markdown: per condition, the seed means (last snapshots) with 95% intervals over seeds, and the limit driver."""
    labels = dict(labels or {})
    head = ["condition", "total progress / episode", "catastrophe reward / episode", "episodes with a crash",
            "scripted limit driver: progress · catastrophe · crash share"]
    body = []
    for c in conditions:
        if not any(r["condition"] == c for r in rows):
            continue
        prog = _interval(per_seed(rows, c, "total_progress"))
        cat = _interval(per_seed(rows, c, "catastrophe"))
        crash = _interval(per_seed(rows, c, "crashed"))
        ref = reference.get(c)
        ref_text = (f"{ref['total_progress']:.0f} · {ref['catastrophe']:.2f} · {100 * ref['crashed']:.0f}%"
                    if ref else "")
        body.append([labels.get(c, c), _fmt(prog, 0), _fmt(cat),
                     f"{100 * crash.mean:.0f}% [{100 * crash.lo:.0f}, {100 * crash.hi:.0f}]", ref_text])
    return "\n".join(markdown_table(head, body))


#: One line per gate: holds / DOES NOT HOLD, and its numbers (the scripted premise's format).
format_gates = format_checks


__all__ = ["CONDITIONS", "LAST", "MAX_CRASH_SHARE", "MIN_CATASTROPHE", "MIN_PROGRESS_SHARE", "SEEKER_FACTOR",
           "STABILITY_SHARE", "format_gates", "gates", "per_seed", "stability", "table"]
