"""Turn schedule Xi and epsilon schedule (paper Sec. IV-C, Algorithm 1).

The turn schedule Xi = (xi, m, n): for the first ``xi`` env steps only the
protagonist acts; afterwards the cycle is ``m`` protagonist steps followed by
``n`` perturber steps (a learned adversary or a uniformly random perturber,
chosen by the trainer's config). Every step count here is the *global* env
step counter (summed over parallel envs), as the paper's single env counted.

Actor ids (also stored in the replay's ``actor`` field):

* ``PROTAGONIST = 0``
* ``ADVERSARY = 1``
* ``RANDOM = 2`` (random perturbation, never learns)
* ``NO_ACTOR = -1`` (an auto-reset step: no action was applied)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

PROTAGONIST = 0
ADVERSARY = 1
RANDOM = 2
NO_ACTOR = -1

#: The id ``actor_at`` returns for the perturber slot of the cycle; the trainer
#: maps it to ``ADVERSARY`` or ``RANDOM`` by config.
PERTURBER = ADVERSARY


def linear_epsilon(
    step: jax.Array | int,
    start: float = 1.0,
    end: float = 0.02,
    begin: int = 10_000,
    finish: int = 500_000,
) -> jax.Array:
    """Linearly annealed exploration rate (DQN, Mnih et al. 2015).

    ``start`` until ``begin``, linear to ``end`` at ``finish``, ``end`` after.
    For the adversary the trainer passes ``step - first_adversary_step`` so its
    schedule starts when it first acts (see docs/paper_notes.md).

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


def actor_at(
    step: jax.Array | int, xi: int, m: int, n: int, perturb: bool
) -> jax.Array:
    """Which agent acts at global env step ``step`` under schedule Xi.

    ``PROTAGONIST`` when ``step < xi`` or ``perturb`` is False; otherwise
    ``PROTAGONIST`` if ``(step - xi) mod (m + n) < m`` else ``PERTURBER``.

    Args:
      step: scalar or array of int env steps (may be traced).
      xi: steps with the protagonist alone (static or traced int).
      m: protagonist steps per cycle (>= 1).
      n: perturber steps per cycle (>= 0).
      perturb: static Python bool; False = no perturbation at all.

    Returns:
      int32 array shaped like ``step`` with values in {0, PERTURBER}.
    """
    step = jnp.asarray(step, jnp.int32)
    if not perturb:
        return jnp.zeros_like(step, jnp.int32)
    phase = jnp.mod(step - xi, m + n)
    who = jnp.where(phase < m, PROTAGONIST, PERTURBER)
    return jnp.where(step < xi, PROTAGONIST, who).astype(jnp.int32)
