"""Tests for rararl_jax.schedule: epsilon schedule and turn schedule Xi."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rararl_jax import schedule
from rararl_jax.schedule import ACTOR_NAMES, ADVERSARY, NO_ACTOR, PROTAGONIST, RANDOM, Epsilon, Turns

TRANSFORMS = [pytest.param(lambda f: f, id="eager"), pytest.param(jax.jit, id="jit")]


def test_constants():
    assert (PROTAGONIST, ADVERSARY, RANDOM, NO_ACTOR) == (0, 1, 2, -1)
    assert ACTOR_NAMES[PROTAGONIST] == "protagonist" and ACTOR_NAMES[ADVERSARY] == "adversary"
    assert ACTOR_NAMES[RANDOM] == "random"


@pytest.mark.parametrize("tf", TRANSFORMS)
def test_linear_epsilon_matches_numpy(tf):
    steps = np.concatenate([np.random.default_rng(0).integers(0, 700_000, 200), [0, 10_000, 500_000, 600_000]])
    got = np.asarray(tf(lambda s: schedule.linear_epsilon(s))(jnp.asarray(steps)))
    ref = np.interp(steps, [10_000, 500_000], [1.0, 0.02])
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6)
    assert got.dtype == np.float32
    got2 = float(tf(lambda s: schedule.linear_epsilon(s, 0.5, 0.1, 0, 100))(jnp.int32(50)))
    assert got2 == pytest.approx(0.3, abs=1e-6)
    # An agent's schedule is the same curve shifted by its offset (the adversary's starts at xi).
    shifted = Epsilon(1.0, 0.02, 10_000, 500_000, offset=1_000)
    np.testing.assert_allclose(np.asarray(tf(shifted)(jnp.asarray(steps + 1_000))), ref, rtol=1e-5, atol=1e-6)


def _actor_ref(step, xi, m, n, perturber):
    if perturber is None or step < xi:
        return PROTAGONIST
    return PROTAGONIST if (step - xi) % (m + n) < m else perturber


@pytest.mark.parametrize("tf", TRANSFORMS)
@pytest.mark.parametrize("xi,m,n,perturber", [(0, 10, 1, ADVERSARY), (17, 3, 2, ADVERSARY), (5, 4, 1, None),
                                              (3, 2, 0, ADVERSARY), (4, 3, 1, RANDOM)])
def test_actor_at_matches_python(tf, xi, m, n, perturber):
    steps = np.arange(0, 120)
    got = np.asarray(tf(lambda s: schedule.actor_at(s, Turns(xi, m, n, perturber)))(jnp.asarray(steps)))
    assert got.dtype == np.int32
    assert got.tolist() == [_actor_ref(int(s), xi, m, n, perturber) for s in steps]


def test_actor_at_scalar_cycle():
    # paper's Xi: after xi, 10 protagonist steps then 1 adversary step
    xi = 550_000
    turns = Turns(xi, 10, 1, ADVERSARY)
    assert int(schedule.actor_at(xi - 1, turns)) == PROTAGONIST
    assert [int(schedule.actor_at(xi + i, turns)) for i in range(12)] == [0] * 10 + [1, 0]
