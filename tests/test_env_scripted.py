"""Scripted driver, random policy and perturbation checks (paper's adversary premise)."""

import jax
import numpy as np
import pytest

import rararl_jax  # noqa: F401  (sets XLA flags)
from rararl_jax.env import make_env, random_policy, rollout, save_filmstrip, scripted_driver, wall_seeker


def _batch(env, policy, perturber, n, steps, seed=0):
    f = jax.jit(jax.vmap(lambda k: rollout(env, policy, k, steps, perturber=perturber, render_frames=False)[1]))
    m = f(jax.random.split(jax.random.key(seed), n))
    return {k: np.asarray(v) for k, v in m.items()}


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


def test_rollout_perturbs_once_after_every_ten_steps():
    env = make_env("oval", obs_type="state")
    _, m = jax.jit(lambda k: rollout(env, scripted_driver, k, 33, perturber=wall_seeker,
                                     render_frames=False))(jax.random.key(0))
    assert np.flatnonzero(np.asarray(m["perturbed"])).tolist() == [10, 21, 32]


def test_rollout_frames_and_filmstrip(tmp_path):
    env = make_env("oval", obs_type="state")
    frames, m = jax.jit(lambda k: rollout(env, scripted_driver, k, 24))(jax.random.key(0))
    assert frames.shape == (24, 84, 84, 3) and frames.dtype == np.uint8
    assert m["reward"].shape == (24,)
    path = tmp_path / "strip.png"
    save_filmstrip(frames, str(path), num_panels=4)
    from PIL import Image

    img = Image.open(path)
    assert img.size == (4 * 88 * 2, 88 * 2)
