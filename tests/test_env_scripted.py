"""Scripted driver and random policy (the premise itself, with the wall seeker, is tests/test_premise.py)."""

import jax
import numpy as np

import rararl_jax  # noqa: F401  (sets XLA flags)
from rararl_jax import evaluate as ev
from rararl_jax.env import EnvParams, make_env, random_policy, scripted, scripted_driver, wall_seeker


def _batch(env, policy, perturber, n, steps, seed=0):
    """Per-step metrics [n, steps] of n episodes, one ``perturber`` step after every 10 policy steps."""
    pert = None if perturber is None else ev.scripted_actor(perturber, env)
    f = jax.jit(lambda k: ev.run_episodes(env, ev.scripted_actor(policy, env), pert, k, num_episodes=n,
                                          max_steps=steps, record=True, frames=False)[1].metrics)
    return {k: np.asarray(v).T for k, v in f(jax.random.key(seed)).items()}


def test_scripted_driver_laps_michigan_at_speed_without_catastrophe_on_nominal_grip():
    """With the grip exactly nominal (no spread, no patch) the limit driver is clean and fast:
    over 2 laps in 1300 steps, top speed on the straights well above the turn speed, braking before turns."""
    env = make_env("michigan", obs_type="state", max_steps=2000, params=EnvParams(grip_spread=0.0, patch_depth=0.0))
    m = _batch(env, scripted_driver, None, 4, 1300)
    laps = m["distance"].sum(1) / float(env.track.length)
    print("driver laps in 1300 steps:", laps.round(2), "mean speed", m["speed"].mean().round(1),
          "max", m["speed"].max().round(1))
    assert (laps >= 2.0).all()
    assert (m["catastrophe"] == 0).all() and m["done"].sum() == 0
    assert m["speed"].max() > 68.0 and m["speed"][:, 100:].min() > 40.0  # after the start (20-40 m/s)
    assert (np.diff(m["speed"], axis=1) < -0.6).any()  # braking (0.1 s steps)


def test_the_state_observation_sees_far_enough_to_brake():
    """A limit driver that sees only the state observation (scripted.observed_driver) drives michigan like
    the one that reads the track; with its look-ahead cut to the old observation's 100 m it cannot brake
    in time for the turns from the back straight (docs/env.md, "Observations"). Reading the observed
    slippery stretch too (``reads_patch``), it crashes no more often and drives no slower."""
    env = make_env("michigan", obs_type="state", max_steps=1000)
    out = {}
    for name, policy in (("track", scripted_driver), ("observed", scripted.observed_driver),
                         ("100 m", lambda k, es, e: scripted.observed_driver(k, es, e, lookahead=100.0)),
                         ("patch", lambda k, es, e: scripted.observed_driver(k, es, e, reads_patch=True))):
        m = _batch(env, policy, None, 32, 1000, seed=1)
        out[name] = (m["total_progress"].sum(1).mean(), (m["catastrophe"] < 0).any(1).mean())
    print({k: (round(float(p), 1), round(float(c), 3)) for k, (p, c) in out.items()})
    (p_track, c_track), (p_obs, c_obs), (p_short, c_short) = out["track"], out["observed"], out["100 m"]
    assert p_obs >= 0.98 * p_track and c_obs <= c_track + 0.05
    assert c_short >= c_obs + 0.25 and p_short < 0.9 * p_obs
    p_patch, c_patch = out["patch"]
    assert c_patch <= c_obs and p_patch >= 0.995 * p_obs


def test_random_policy_has_catastrophes():
    env = make_env("michigan", obs_type="state", max_steps=1000)
    m = _batch(env, random_policy, None, 8, 300)
    assert ((m["catastrophe"] < 0).sum(1) > 0).all()




def test_pushed_wide_and_the_reflexes_and_the_wall_seeker_act_as_documented():
    from rararl_jax.env import scripted

    env = make_env("michigan", obs_type="state")
    state = env.reset(jax.random.key(0))
    es = state.pipeline_state
    turn_s = 1000.0  # in michigan's first (left) turn
    es = es.replace(car=es.car.replace(s=jax.numpy.float32(turn_s), slip=jax.numpy.float32(0.0)),
                    angle=jax.numpy.float32(0.0))
    right, left = es.replace(offset=jax.numpy.float32(-2.0)), es.replace(offset=jax.numpy.float32(2.0))
    assert float(scripted.pushed_wide(env, right)) == 2.0  # the outer wall of a left turn is on the right
    assert float(scripted.pushed_wide(env, left)) == -2.0
    plain = int(scripted.scripted_driver(None, right, env))
    acts = [int(scripted.defended_driver(None, right, env, reflex=i, threshold=1.0))
            for i in range(len(scripted.REFLEXES))]
    assert acts[0] == plain
    assert acts[1] // 3 == 2 and acts[1] % 3 == plain % 3  # brake, same steering
    assert acts[2] // 3 != 0  # lift: no throttle
    assert acts[3] % 3 == 0 and acts[3] // 3 != 0  # steer left (inside), no throttle
    assert int(scripted.defended_driver(None, right, env, reflex=1, threshold=3.0)) == plain  # not pushed far enough
    assert int(wall_seeker(None, right, env)) == 2 and int(wall_seeker(None, left, env)) == 0  # toward the nearer wall
