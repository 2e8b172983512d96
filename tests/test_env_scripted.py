"""Scripted driver, random policy and perturbation checks (paper's adversary premise)."""

import jax
import numpy as np

import rararl_jax  # noqa: F401  (sets XLA flags)
from rararl_jax import evaluate as ev
from rararl_jax.env import make_env, random_policy, scripted_driver, wall_seeker


def _batch(env, policy, perturber, n, steps, seed=0):
    """Per-step metrics [n, steps] of n episodes, one ``perturber`` step after every 10 policy steps."""
    pert = None if perturber is None else ev.scripted_actor(perturber, env)
    f = jax.jit(lambda k: ev.run_episodes(env, ev.scripted_actor(policy, env), pert, k, num_episodes=n,
                                          max_steps=steps, record=True, frames=False)[1].metrics)
    return {k: np.asarray(v).T for k, v in f(jax.random.key(seed)).items()}


def test_scripted_driver_laps_michigan_without_catastrophe():
    env = make_env("michigan", obs_type="state", max_steps=2000)
    m = _batch(env, scripted_driver, None, 4, 1300)
    laps = m["distance"].sum(1) / float(env.track.length)
    print("driver laps in 1300 steps:", laps.round(2), "mean speed", m["speed"].mean().round(1))
    assert (laps >= 1.0).all()
    assert (m["catastrophe"] == 0).all() and m["done"].sum() == 0


def test_random_policy_has_catastrophes():
    env = make_env("michigan", obs_type="state", max_steps=1000)
    m = _batch(env, random_policy, None, 8, 300)
    assert ((m["catastrophe"] < 0).sum(1) > 0).all()


def test_wall_seeker_crashes_driver_more_than_random_perturbation():
    """One perturbation step after every 10 driver steps (period 11), 32 episodes of 1000 steps."""
    env = make_env("michigan", obs_type="state", max_steps=1000)
    res = {}
    for name, pert in (("random", random_policy), ("wall_seeker", wall_seeker)):
        m = _batch(env, scripted_driver, pert, 32, 1000, seed=1)
        cat = (m["catastrophe"] < 0).sum(1)
        res[name] = (cat.mean(), (cat > 0).mean(), m["damage"].sum(1).mean())
        print(f"{name}: catastrophe steps/episode {cat.mean():.2f}, episodes with a catastrophe "
              f"{(cat > 0).mean():.2f}, wall hits/episode {m['damage'].sum(1).mean():.2f}")
    assert res["wall_seeker"][0] > 5 * res["random"][0] + 0.5
    assert res["wall_seeker"][1] >= 0.25
    assert res["random"][1] <= 0.25
