"""Turn schedule Xi and epsilon schedules (paper Sec. IV-C, Algorithm 1).

The turn schedule Xi = (xi, m, n): for the first ``xi`` steps only the
protagonist acts; afterwards the cycle is ``m`` protagonist steps followed by
``n`` perturber steps (a learned adversary or a uniformly random perturber).
:class:`Turns` holds it as static data and :func:`actor_at` answers "who acts
at this step"; both training and evaluation ask it, through
:func:`rararl_jax.rollout.turn`.

Actor ids (also stored in the replay's ``actor`` field):

* ``PROTAGONIST = 0``
* ``ADVERSARY = 1``
* ``RANDOM = 2`` (random perturbation, never learns)
* ``NO_ACTOR = -1`` (an auto-reset step: no action was applied)
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

PROTAGONIST = 0
ADVERSARY = 1
RANDOM = 2
NO_ACTOR = -1

#: Actor names, indexed by actor id (metrics rows use them: ``adversary_steps``, ...).
ACTOR_NAMES = ("protagonist", "adversary", "random")


@dataclasses.dataclass(frozen=True)
class Turns:
    """Schedule Xi as static data.

    Attributes:
      xi: steps with the protagonist alone (in the clock :func:`actor_at` is given).
      m: protagonist steps per cycle (>= 1).
      n: perturber steps per cycle (>= 0).
      perturber: the actor id of the perturbation turns (``ADVERSARY`` or
        ``RANDOM``), or None: no perturbation, the protagonist always acts.
    """

    xi: int
    m: int
    n: int
    perturber: int | None = None


def actor_at(step: jax.Array | int, turns: Turns) -> jax.Array:
    """Who acts at step ``step`` under schedule Xi.

    ``PROTAGONIST`` when ``step < xi`` or there is no perturber; otherwise
    ``PROTAGONIST`` if ``(step - xi) mod (m + n) < m``, else ``turns.perturber``.

    Args:
      step: scalar or array of int steps (may be traced).
      turns: the static schedule.

    Returns:
      int32 array shaped like ``step``: actor ids.
    """
    step = jnp.asarray(step, jnp.int32)
    if turns.perturber is None:
        return jnp.zeros_like(step, jnp.int32)
    phase = jnp.mod(step - turns.xi, turns.m + turns.n)
    who = jnp.where(phase < turns.m, PROTAGONIST, turns.perturber)
    return jnp.where(step < turns.xi, PROTAGONIST, who).astype(jnp.int32)


def linear_epsilon(
    step: jax.Array | int,
    start: float = 1.0,
    end: float = 0.02,
    begin: int = 10_000,
    finish: int = 500_000,
) -> jax.Array:
    """Linearly annealed exploration rate (DQN, Mnih et al. 2015).

    ``start`` until ``begin``, linear to ``end`` at ``finish``, ``end`` after.

    Args:
      step: scalar or array of env steps (int or float, may be traced).
      start, end: epsilon before ``begin`` and after ``finish``.
      begin, finish: env steps where annealing starts and ends
        (``finish > begin``).

    Returns:
      float32 array shaped like ``step``.
    """
    step = jnp.asarray(step, jnp.float32)
    frac = jnp.clip((step - begin) / max(finish - begin, 1), 0.0, 1.0)
    return jnp.asarray(start + frac * (end - start), jnp.float32)


@dataclasses.dataclass(frozen=True)
class Epsilon:
    """One agent's epsilon schedule: :func:`linear_epsilon` of the env step minus ``offset``.

    The protagonist's offset is 0; the adversary's is xi, so its schedule
    starts when it first acts (docs/paper_notes.md). This is the one place
    epsilon is computed, in the scan and on the host.
    """

    start: float
    end: float
    begin: int
    finish: int
    offset: int = 0

    def __call__(self, env_step: jax.Array | int) -> jax.Array:
        """float32 epsilon at global env step ``env_step`` (summed over envs; traced ok)."""
        return linear_epsilon(jnp.asarray(env_step) - self.offset, self.start, self.end, self.begin, self.finish)
