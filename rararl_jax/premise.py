"""The paper's premise, checked with scripted drivers before any agent is trained.

The paper (Sec. I, Fig. 6) rests on two properties of the driving task: a fast
driver is vulnerable, and robustness has a price. ``benchmarks/premise.py``
prints the table of this module's rows (docs/env.md quotes it) and
``tests/test_premise.py`` runs the same checks with fewer episodes. All rows
drive ``michigan`` with state observations and 1000-step episodes from the
same fixed starts (and the same unobserved grip draws), in one compiled program:

* **trade-off**: :func:`~rararl_jax.env.scripted.scripted_driver` at the paces
  of :data:`PACES`, unperturbed (the last is the default limit driver);
* **perturbation**: the limit driver with one uniformly random action, or one
  :func:`~rararl_jax.env.scripted.wall_seeker` action, after every 10 of its own;
* **reflex defences**: :func:`~rararl_jax.env.scripted.defended_driver`, the
  limit driver with a reflex when pushed wide, unperturbed and under the wall
  seeker, and slower drivers under the wall seeker (a margin as the defence).

:func:`checks` states each premise as a verdict with its numbers.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from rararl_jax import evaluate
from rararl_jax._xla import jit
from rararl_jax.env import make_env, scripted

PACES = (0.8, 0.85, 0.9, 0.95, scripted.LIMIT_PACE)
PERTURBERS = ("none", "random", "wall_seeker")
MARGIN_PACES = (0.8, 0.9)
REFLEX_ROWS = (("brake", 0.5), ("brake", 1.0), ("brake", 2.0), ("lift", 0.5), ("lift", 1.0),
               ("steer", 0.5), ("steer", 1.0), ("slow", 0.5), ("slow", 1.0))
PREMISE_SEED = 20_261_216


@dataclasses.dataclass(frozen=True)
class Row:
    """One premise row: a scripted driver, optionally with a reflex, and its perturber."""

    label: str
    pace: float
    perturber: str = "none"
    reflex: str = "none"
    threshold: float = 0.0


def rows() -> list[Row]:
    """The premise table's rows (see the module docstring)."""
    out = [Row(f"pace {p:g}", p) for p in PACES]
    limit = scripted.LIMIT_PACE
    out += [Row(f"pace {limit:g}, {name.replace('_', ' ')} 1 in 11", limit, name) for name in PERTURBERS[1:]]
    out += [Row(f"pace {p:g}, wall seeker 1 in 11 (a margin as the defence)", p, "wall_seeker")
            for p in MARGIN_PACES]
    for reflex, th in REFLEX_ROWS:
        for pert in ("none", "wall_seeker"):
            suffix = "" if pert == "none" else ", wall seeker 1 in 11"
            out.append(Row(f"{reflex} when pushed wide > {th:g} m{suffix}", limit, pert, reflex, th))
    return out


def _actors(env, pace, reflex, threshold, perturber):
    """The row's driver and perturber as evaluator Actors (row values traced)."""

    def drive(key, es, e):
        return scripted.defended_driver(key, es, e, pace=pace, reflex=reflex, threshold=threshold)

    driver = evaluate.scripted_actor(drive, env)
    seeker = evaluate.scripted_actor(scripted.wall_seeker, env)
    rand = evaluate.random_actor()

    def perturb(key, state):
        own = driver.act(key, state)
        return jnp.stack([own, rand.act(key, state), seeker.act(key, state)])[perturber]

    return driver, evaluate.Actor(perturb)


def measure(table_rows: Sequence[Row] | None = None, *, episodes: int = 128, max_steps: int = 1000,
            seed: int = PREMISE_SEED, track: str = "michigan", params=None) -> list[dict]:
    """Run every row's episodes (one vmapped, compiled program) and summarise them.

    ``params`` (EnvParams) replaces the default physics, e.g. to see which
    premise a change would break.

    Returns:
      One dict per row: the row's fields and ``total_progress``, ``pure_progress``,
      ``catastrophe`` (mean catastrophe reward per episode) and ``crash_share``
      (the share of episodes with a catastrophe).
    """
    table_rows = rows() if table_rows is None else list(table_rows)
    env = make_env(track, obs_type="state", max_steps=max_steps, params=params)
    values = {
        "pace": jnp.asarray([r.pace for r in table_rows], jnp.float32),
        "reflex": jnp.asarray([scripted.REFLEXES.index(r.reflex) for r in table_rows], jnp.int32),
        "threshold": jnp.asarray([r.threshold for r in table_rows], jnp.float32),
        "perturber": jnp.asarray([PERTURBERS.index(r.perturber) for r in table_rows], jnp.int32),
    }

    def one(v, key):
        driver, pert = _actors(env, v["pace"], v["reflex"], v["threshold"], v["perturber"])
        m = evaluate.run_episodes(env, driver, pert, key, num_episodes=episodes, max_steps=max_steps)
        return {"total_progress": m.total_progress.mean(), "pure_progress": m.pure_progress.mean(),
                "catastrophe": m.catastrophe.mean(), "crash_share": (m.catastrophe < 0).mean()}

    res = jax.device_get(jit(jax.vmap(one, in_axes=(0, None)))(values, jax.random.key(seed)))
    out = []
    for i, r in enumerate(table_rows):
        out.append({**dataclasses.asdict(r), **{k: float(np.asarray(v)[i]) for k, v in res.items()}})
    return out


# Premise thresholds (issue #13): the cautious driver gives up at least this much progress,
# the limit driver crashes unperturbed in (0, MAX_LIMIT_CRASH] of the episodes, the wall
# seeker's catastrophes are at least SEEKER_FACTOR times random perturbation's, a reflex
# that removes most wall-seeker catastrophes costs at least REFLEX_COST of the progress,
# and no step between adjacent paces raises the crash share by more than MAX_CLIFF.
CAUTIOUS_COST = 0.08
MAX_LIMIT_CRASH = 0.30
SEEKER_FACTOR = 2.0
REFLEX_COST = 0.05
MAX_CLIFF = 0.20


def _find(results, **fields):
    for r in results:
        if all(r[k] == v for k, v in fields.items()):
            return r
    raise KeyError(fields)


def checks(results: Sequence[dict]) -> list[dict]:
    """The premise as verdicts: ``{"name", "holds", "detail"}`` per check.

    ``catastrophe`` is the mean catastrophe reward per episode (<= 0); "more
    catastrophes" means a more negative value.
    """
    limit = scripted.LIMIT_PACE
    trade = [_find(results, pace=p, perturber="none", reflex="none") for p in PACES]
    prog = [r["total_progress"] for r in trade]
    crash = [r["crash_share"] for r in trade]
    cat = [r["catastrophe"] for r in trade]
    alone, rand, seek = (_find(results, pace=limit, perturber=p, reflex="none") for p in PERTURBERS)
    out = [
        {"name": "progress rises with pace", "holds": all(b > a for a, b in zip(prog, prog[1:])),
         "detail": " < ".join(f"{v:.0f}" for v in prog)},
        {"name": "catastrophes rise with pace, no cliff",
         "holds": all(b <= a for a, b in zip(cat, cat[1:])) and cat[-1] < cat[0]
         and all(b - a <= MAX_CLIFF for a, b in zip(crash, crash[1:])),
         "detail": "catastrophe reward " + ", ".join(f"{v:.2f}" for v in cat)
         + "; crash share " + ", ".join(f"{100 * v:.0f}%" for v in crash)},
        {"name": f"a cautious driver (pace {PACES[0]:g}) gives up >= {100 * CAUTIOUS_COST:.0f}% progress",
         "holds": prog[0] <= (1 - CAUTIOUS_COST) * prog[-1],
         "detail": f"{prog[0]:.0f} vs {prog[-1]:.0f} ({100 * (1 - prog[0] / prog[-1]):.1f}% less)"},
        {"name": f"the limit driver crashes unperturbed in (0, {100 * MAX_LIMIT_CRASH:.0f}%] of episodes",
         "holds": 0 < alone["crash_share"] <= MAX_LIMIT_CRASH,
         "detail": f"{100 * alone['crash_share']:.1f}% of episodes"},
        {"name": "random 1-in-11 raises its catastrophes", "holds": rand["catastrophe"] < alone["catastrophe"],
         "detail": f"{rand['catastrophe']:.2f} vs {alone['catastrophe']:.2f} alone"},
        {"name": f"the wall seeker 1-in-11 raises them to >= {SEEKER_FACTOR:g}x random's",
         "holds": seek["catastrophe"] <= SEEKER_FACTOR * rand["catastrophe"] < 0,
         "detail": f"{seek['catastrophe']:.2f} vs {rand['catastrophe']:.2f} "
                   f"({seek['catastrophe'] / min(rand['catastrophe'], -1e-9):.1f}x)"},
    ]
    cheap = []
    for reflex, th in REFLEX_ROWS:
        r_alone = _find(results, reflex=reflex, threshold=th, perturber="none")
        r_seek = _find(results, reflex=reflex, threshold=th, perturber="wall_seeker")
        removes = (r_seek["catastrophe"] > 0.5 * seek["catastrophe"]
                   or r_seek["crash_share"] < 0.5 * seek["crash_share"])
        cost = 1 - r_alone["total_progress"] / alone["total_progress"]
        if removes and cost < REFLEX_COST:
            cheap.append(f"{reflex} > {th:g} m (costs {100 * cost:.1f}%)")
    out.append({"name": f"no reflex removes most wall-seeker catastrophes for < {100 * REFLEX_COST:.0f}% progress",
                "holds": not cheap, "detail": "; ".join(cheap) or f"{len(REFLEX_ROWS)} reflexes tried"})
    return out


def format_table(results: Sequence[dict]) -> str:
    """Markdown table of :func:`measure`'s rows."""
    lines = ["| row | total progress / episode | pure progress / episode | catastrophe reward / episode "
             "| episodes with a catastrophe |", "|---|---:|---:|---:|---:|"]
    for r in results:
        lines.append(f"| {r['label']} | {r['total_progress']:.1f} | {r['pure_progress']:.1f} "
                     f"| {r['catastrophe']:.2f} | {100 * r['crash_share']:.0f}% |")
    return "\n".join(lines)


def format_checks(verdicts: Sequence[dict]) -> str:
    """One line per check: holds / does not hold, and its numbers."""
    return "\n".join(f"- {'holds' if v['holds'] else 'DOES NOT HOLD'}: {v['name']} ({v['detail']})"
                     for v in verdicts)
