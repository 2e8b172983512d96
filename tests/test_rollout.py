"""Tests for rararl_jax.rollout: the one turn step (who acts, acting, stepping, episode sums)
that training, evaluation and the filmstrips share."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

from rararl_jax import evaluate as ev
from rararl_jax import figures, rollout, schedule
from rararl_jax.agent import EnsembleQNetwork, ensemble
from rararl_jax.config import load_config
from rararl_jax.env import make_env, scripted_driver, wall_seeker
from rararl_jax.schedule import ADVERSARY, NO_ACTOR, PROTAGONIST, RANDOM, Turns

TRANSFORMS = [pytest.param(lambda f: f, id="eager", marks=pytest.mark.slow), pytest.param(jax.jit, id="jit")]
N = 3


@pytest.fixture(scope="module")
def env():
    return make_env("oval", obs_type="state", max_steps=50)


def _leaves(tree):
    """Leaves as NumPy arrays (typed PRNG keys as their key data)."""
    raw = lambda x: jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x  # noqa: E731
    return [np.asarray(raw(x)) for x in jax.tree.leaves(tree)]


def _const(action):
    """An actor that always plays ``action`` (so the actions show who acted)."""
    return rollout.Actor(lambda key, s: jnp.full((s.obs.shape[0],), action, jnp.int32))


@pytest.mark.parametrize("tf", TRANSFORMS)
def test_turn_follows_the_schedule_and_steps_every_env(env, tf):
    turns = Turns(xi=2, m=3, n=1, perturber=RANDOM)
    state = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), N))
    keys = (jax.random.key(1), jax.random.key(2))
    step = tf(lambda t, s: rollout.turn(env, turns, t, s, _const(4), _const(8), keys))
    whos = []
    for t in range(10):
        out = step(jnp.int32(t), state)
        assert out.who.dtype == jnp.int32 and out.actions.shape == (N,) and out.actors.shape == (N,)
        want = schedule.actor_at(t, turns)
        assert int(out.who) == int(want)
        # only the actor whose turn it is chooses, and every env gets its action
        np.testing.assert_array_equal(np.asarray(out.actions), 8 if int(want) == RANDOM else 4)
        np.testing.assert_array_equal(np.asarray(out.actors), int(want))
        expect = jax.vmap(env.step)(state, out.actions)  # eager: floats may differ from jit in the last bits
        for a, b in zip(_leaves(out.state), _leaves(expect)):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-3)
        whos.append(int(out.who))
        state = out.state
    assert whos == [0, 0, 0, 0, 0, RANDOM, 0, 0, 0, RANDOM]


def test_turn_without_perturber_and_done_envs(env):
    state = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), N))
    state = state.replace(done=jnp.array([0.0, 1.0, 0.0]))
    out = rollout.turn(env, Turns(0, 1, 1, None), jnp.int32(1), state, _const(2), None,
                       (jax.random.key(1), jax.random.key(2)))
    assert int(out.who) == PROTAGONIST
    assert np.asarray(out.actors).tolist() == [PROTAGONIST, NO_ACTOR, PROTAGONIST]


def test_ensemble_actor_acts_on_the_risk_adjusted_values():
    net = EnsembleQNetwork(num_heads=4, num_actions=5, torso="mlp", mlp_features=(8,), hidden=8)
    obs = jax.random.normal(jax.random.key(0), (6, 3))
    params = net.init(jax.random.key(1), obs)
    q = np.asarray(net.apply(params, obs))
    state = type("S", (), {"obs": obs})()
    heads = jnp.array([0, 1, 2, 3, 0, 1])
    for sign, lam in ((ensemble.RISK_AVERSE, 0.0), (ensemble.RISK_AVERSE, 5.0), (ensemble.RISK_SEEKING, 5.0)):
        greedy = rollout.ensemble_actor(net.apply, params, lam, sign)
        want = np.argmax(q.mean(1) + sign * lam * q.var(1), axis=-1)
        np.testing.assert_array_equal(np.asarray(greedy.act(jax.random.key(2), state)), want)
        drawn = rollout.ensemble_actor(net.apply, params, lam, sign, heads=heads)
        want = np.argmax(q[np.arange(6), np.asarray(heads)] + sign * lam * q.var(1), axis=-1)
        np.testing.assert_array_equal(np.asarray(drawn.act(jax.random.key(2), state)), want)
    np.testing.assert_allclose(np.asarray(greedy.value(obs)), q.mean(1).max(-1), rtol=1e-6)
    explore = rollout.ensemble_actor(net.apply, params, 0.0, -1.0, epsilon=1.0).act(jax.random.key(3), state)
    assert explore.dtype == jnp.int32 and set(np.asarray(explore).tolist()) <= set(range(5))


def test_ensemble_actor_without_the_risk_term_acts_on_the_head_mean_and_probes_the_term():
    net = EnsembleQNetwork(num_heads=4, num_actions=5, torso="mlp", mlp_features=(8,), hidden=8)
    obs = jax.random.normal(jax.random.key(0), (64, 3))
    params = net.init(jax.random.key(1), obs)
    q = np.asarray(net.apply(params, obs), np.float64)
    state = type("S", (), {"obs": obs})()
    lam = 50.0  # large enough that the term changes some choices
    plain = rollout.ensemble_actor(net.apply, params, lam, ensemble.RISK_AVERSE, risk_term=False)
    actions, probe = plain.probe(jax.random.key(2), state)
    np.testing.assert_array_equal(np.asarray(actions), np.argmax(q.mean(1), axis=-1))
    np.testing.assert_array_equal(np.asarray(plain.act(jax.random.key(2), state)), np.asarray(actions))
    adjusted = np.argmax(q.mean(1) - lam * q.var(1), axis=-1)
    flips = adjusted != np.argmax(q.mean(1), axis=-1)
    assert 0 < flips.sum() < 64
    np.testing.assert_array_equal(np.asarray(probe.flip), flips.astype(np.float32))
    chosen = q.var(1)[np.arange(64), np.asarray(actions)]
    np.testing.assert_allclose(np.asarray(probe.term), lam * chosen, rtol=1e-4)
    with_term = rollout.ensemble_actor(net.apply, params, lam, ensemble.RISK_AVERSE)
    np.testing.assert_array_equal(np.asarray(with_term.act(jax.random.key(2), state)), adjusted)
    # a random actor has no probe: the turn reports NaN for it
    acts, nan_probe = rollout.act_and_probe(rollout.random_actor(5), jax.random.key(3), state)
    assert acts.shape == (64,) and np.isnan(np.asarray(nan_probe.term)).all()


def test_episode_sums_add_and_finish():
    sums = rollout.EpisodeSums.zeros(3)
    met = {k: jnp.array([1.0, 2.0, 3.0]) for k in rollout.EPISODE_SUMS}
    sums = rollout.add_step(sums, met, jnp.array([1.0, 0.0, 1.0]))
    sums = rollout.add_step(sums, met, jnp.array([1.0, 1.0, 1.0]))
    np.testing.assert_array_equal(np.asarray(sums.catastrophe), [2.0, 2.0, 6.0])
    np.testing.assert_array_equal(np.asarray(sums.length), [2.0, 1.0, 2.0])
    kept, ended = rollout.finish_episodes(sums, jnp.array([0.0, 1.0, 1.0]))
    np.testing.assert_array_equal(np.asarray(kept.reward), [2.0, 0.0, 0.0])
    np.testing.assert_array_equal(np.asarray(ended.reward), [0.0, 2.0, 6.0])
    np.testing.assert_array_equal(np.asarray(ended.length), [0.0, 1.0, 2.0])


def test_training_and_evaluation_take_their_steps_through_turn(env, monkeypatch):
    calls = []
    original = rollout.turn

    def spy(*args, **kwargs):
        calls.append(args[1])
        return original(*args, **kwargs)

    monkeypatch.setattr(rollout, "turn", spy)
    from rararl_jax.train import make_train

    cfg = load_config("bsdqnadvriskaverse", "smoke", ["train.chunk_steps=8"])
    fns = make_train(cfg)
    jax.eval_shape(fns.train_chunk, jax.eval_shape(fns.init, jax.random.key(0)))
    assert calls == [Turns(cfg.schedule.xi // cfg.env.num_envs, 10, 1, ADVERSARY)]
    jax.eval_shape(lambda k: ev.run_episodes(env, _const(1), ev.random_actor(), k, num_episodes=2,
                                             max_steps=5, perturb_every=3), jax.random.key(0))
    assert calls[1] == Turns(0, 3, 1, ADVERSARY)


def test_filmstrip_rollout_perturbs_once_after_every_ten_steps():
    env = make_env("oval", obs_type="state")
    _, rec = jax.jit(lambda k: ev.run_episodes(
        env, ev.scripted_actor(scripted_driver, env), ev.scripted_actor(wall_seeker, env), k,
        num_episodes=1, max_steps=33, record=True, frames=False))(jax.random.key(0))
    assert rec.frames is None
    assert np.flatnonzero(np.asarray(rec.actors)[:, 0] == ADVERSARY).tolist() == [10, 21, 32]


def test_filmstrip_frames_and_png(tmp_path):
    env = make_env("oval", obs_type="state")
    run = jax.jit(lambda k: ev.run_episodes(env, ev.scripted_actor(scripted_driver, env), None, k,
                                            num_episodes=1, max_steps=24, record=True, view="top_down"))
    ep, rec = run(jax.random.key(0))
    frames = np.asarray(rec.frames)[:, 0]
    assert frames.shape == (24, 84, 84, 3) and frames.dtype == np.uint8
    assert rec.metrics["reward"].shape == (24, 1)
    np.testing.assert_allclose(np.asarray(rec.metrics["reward"]).sum(0), np.asarray(ep.reward), rtol=1e-5)
    _, again = run(jax.random.key(0))  # same key, same rollout
    np.testing.assert_array_equal(np.asarray(again.frames)[:, 0], frames)
    path = tmp_path / "strip.png"
    figures.save_filmstrip(frames, str(path), num_panels=4)
    assert Image.open(path).size == (4 * 88 * 2, 88 * 2)
