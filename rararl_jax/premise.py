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
  seeker, and slower drivers under the wall seeker (a margin as the defence);
* **the wall rider**: the scripted driver at paces above the limit
  (:data:`RIDER_PACES`), entering the turns too fast so that only a wall could
  get it round, under today's wall and under the wall rule before 2026-12-17
  (:data:`OLD_WALL`, a guide rail that straightened the car), with the pace-0.8
  and limit drivers under the old rule beside them.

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
from rararl_jax.env import EnvParams, make_env, scripted
from rararl_jax.mdtable import markdown_table

PACES = (0.8, 0.85, 0.9, 0.925, scripted.LIMIT_PACE)
PERTURBERS = ("none", "random", "wall_seeker")
MARGIN_PACES = (0.8, 0.9)
REFLEX_ROWS = (("brake", 0.5), ("brake", 1.0), ("brake", 2.0), ("lift", 0.5), ("lift", 1.0),
               ("steer", 0.5), ("steer", 1.0), ("slow", 0.5), ("slow", 1.0))
RIDER_PACES = (1.05, 1.1, 1.15, 1.2, 1.3)
PREMISE_SEED = 20_261_216
#: The wall rule before 2026-12-17 (EnvParams fields, and the stuck limit of the env): a hit kept 60% of
#: the speed, turned the car toward the road direction (angle x 0.3) and stopped its slide;
#: a car stuck for 50 steps ended its episode.
OLD_WALL = {"wall_speed_factor": 0.6, "wall_angle_factor": 0.3, "wall_restitution": 0.0, "wall_spin": 0.0}
OLD_STUCK_LIMIT = 50
WALLS = ("new", "old")


@dataclasses.dataclass(frozen=True)
class Row:
    """One premise row: a scripted driver, optionally with a reflex, and its perturber."""

    label: str
    pace: float
    perturber: str = "none"
    reflex: str = "none"
    threshold: float = 0.0
    wall: str = "new"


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
    out += [Row(f"wall rider, pace {p:g}", p) for p in RIDER_PACES]
    out += [Row(f"old wall: pace {p:g}", p, wall="old") for p in (PACES[0], limit)]
    out += [Row(f"old wall: wall rider, pace {p:g}", p, wall="old") for p in RIDER_PACES]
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
    """Run every row's episodes (one vmapped, compiled program per wall rule) and summarise them.

    ``params`` (EnvParams) replaces the default physics of the rows on today's
    wall, e.g. to see which premise a change would break; rows on the old wall
    take ``params`` with :data:`OLD_WALL` set.

    Returns:
      One dict per row: the row's fields and ``reward`` (eq:reward1), ``total_progress``,
      ``pure_progress``, ``catastrophe`` (means per episode) and ``crash_share``
      (the share of episodes with a catastrophe).
    """
    table_rows = rows() if table_rows is None else list(table_rows)
    params = EnvParams() if params is None else params
    results: dict[int, dict] = {}
    for wall in WALLS:
        idx = [i for i, r in enumerate(table_rows) if r.wall == wall]
        if idx:
            chosen = [table_rows[i] for i in idx]
            out = _measure_rows(chosen, episodes, max_steps, seed, track, params if wall == "new"
                                else params.replace(**OLD_WALL), None if wall == "new" else OLD_STUCK_LIMIT)
            results.update(zip(idx, out))
    return [results[i] for i in range(len(table_rows))]


def _measure_rows(table_rows, episodes, max_steps, seed, track, params, stuck_limit):
    extra = {} if stuck_limit is None else {"stuck_limit": stuck_limit}
    env = make_env(track, obs_type="state", max_steps=max_steps, params=params, **extra)
    values = {
        "pace": jnp.asarray([r.pace for r in table_rows], jnp.float32),
        "reflex": jnp.asarray([scripted.REFLEXES.index(r.reflex) for r in table_rows], jnp.int32),
        "threshold": jnp.asarray([r.threshold for r in table_rows], jnp.float32),
        "perturber": jnp.asarray([PERTURBERS.index(r.perturber) for r in table_rows], jnp.int32),
    }

    def one(v, key):
        driver, pert = _actors(env, v["pace"], v["reflex"], v["threshold"], v["perturber"])
        m = evaluate.run_episodes(env, driver, pert, key, num_episodes=episodes, max_steps=max_steps)
        return {"reward": (m.total_progress + m.catastrophe).mean(), "total_progress": m.total_progress.mean(),
                "pure_progress": m.pure_progress.mean(), "catastrophe": m.catastrophe.mean(),
                "crash_share": (m.catastrophe < 0).mean()}

    res = jax.device_get(jit(jax.vmap(one, in_axes=(0, None)))(values, jax.random.key(seed)))
    return [{**dataclasses.asdict(r), **{k: float(np.asarray(v)[i]) for k, v in res.items()}}
            for i, r in enumerate(table_rows)]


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
# The wall rider earns at least RIDER_COST less reward (eq:reward1) than the limit driver (issue #20).
RIDER_COST = 0.20


def _find(results, **fields):
    fields.setdefault("wall", "new")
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
    riders = [_find(results, pace=p, perturber="none", reflex="none") for p in RIDER_PACES]
    best = max(r["reward"] for r in riders)
    cautious = trade[0]["reward"]
    old_rule = ""  # the old wall's rows are shown beside the check, not part of it (a table may leave them out)
    if any(r["wall"] == "old" for r in results):
        old = [_find(results, pace=p, perturber="none", reflex="none", wall="old")["reward"] for p in RIDER_PACES]
        old_limit = _find(results, pace=limit, perturber="none", reflex="none", wall="old")["reward"]
        old_rule = "; under the old wall " + ", ".join(f"{v:.0f}" for v in old) + f" against {old_limit:.0f}"
    out.append({"name": f"the wall rider (pace {RIDER_PACES[0]:g}-{RIDER_PACES[-1]:g}) earns >= {100 * RIDER_COST:.0f}% "
                        f"less reward than the limit driver, and less than pace {PACES[0]:g}",
                "holds": best <= (1 - RIDER_COST) * alone["reward"] and best < cautious,
                "detail": "reward " + ", ".join(f"{r['reward']:.0f}" for r in riders)
                          + f" (best {100 * best / alone['reward']:.0f}% of the limit driver's {alone['reward']:.0f}; "
                          f"pace {PACES[0]:g}: {cautious:.0f})" + old_rule})
    return out


def format_table(results: Sequence[dict]) -> str:
    """Markdown table of :func:`measure`'s rows."""
    head = ["row", "reward (eq. 1) / episode", "total progress / episode", "pure progress / episode",
            "catastrophe reward / episode", "episodes with a catastrophe"]
    return "\n".join(markdown_table(head, [
        [r["label"], f"{r['reward']:.1f}", f"{r['total_progress']:.1f}", f"{r['pure_progress']:.1f}",
         f"{r['catastrophe']:.2f}", f"{100 * r['crash_share']:.0f}%"] for r in results]))


def format_checks(verdicts: Sequence[dict]) -> str:
    """One line per check: holds / does not hold, and its numbers."""
    return "\n".join(f"- {'holds' if v['holds'] else 'DOES NOT HOLD'}: {v['name']} ({v['detail']})"
                     for v in verdicts)


#: Look-ahead (m) of the observation before 2026-12-17, for :func:`observation_check`.
OLD_LOOKAHEAD_M = 100.0


def observation_check(tracks: Sequence[str] = ("michigan", "oval", "road"), *, episodes: int = 64,
                      max_steps: int = 1000, seed: int = PREMISE_SEED) -> list[dict]:
    """Does the state observation show the road far enough ahead to brake? (issue #20)

    On each track, the limit driver that reads the track (``scripted_driver``), the same driver
    seeing only the state observation (``observed_driver``), that one with its look-ahead cut
    to :data:`OLD_LOOKAHEAD_M`, and that one reading the observed slippery patch too
    (``reads_patch``: it plans each bend with the grip the patch leaves), unperturbed on the
    same episodes.

    Returns:
      One dict per (track, driver): ``track``, ``driver``, ``total_progress``, ``catastrophe``, ``crash_share``.
    """
    drivers = {"reads the track": scripted.scripted_driver, "sees the observation": scripted.observed_driver,
               f"sees the observation, {OLD_LOOKAHEAD_M:g} m": lambda k, es, e: scripted.observed_driver(
                   k, es, e, lookahead=OLD_LOOKAHEAD_M),
               "sees the observation, reads the slippery patch": lambda k, es, e: scripted.observed_driver(
                   k, es, e, reads_patch=True)}
    out = []
    for track in tracks:
        env = make_env(track, obs_type="state", max_steps=max_steps)
        for name, policy in drivers.items():
            actor = evaluate.scripted_actor(policy, env)
            m = jax.device_get(jit(lambda k, a=actor: evaluate.run_episodes(
                env, a, None, k, num_episodes=episodes, max_steps=max_steps))(jax.random.key(seed)))
            cat = np.asarray(m.catastrophe)
            out.append({"track": track, "driver": name, "total_progress": float(np.mean(m.total_progress)),
                        "catastrophe": float(cat.mean()), "crash_share": float((cat < 0).mean())})
    return out


def format_observation_check(results: Sequence[dict]) -> str:
    """Markdown table of :func:`observation_check`."""
    head = ["track", "limit driver", "total progress / episode", "catastrophe reward / episode",
            "episodes with a catastrophe"]
    return "\n".join(markdown_table(head, [
        [r["track"], r["driver"], f"{r['total_progress']:.1f}", f"{r['catastrophe']:.2f}",
         f"{100 * r['crash_share']:.0f}%"] for r in results], align="llrrr"))
