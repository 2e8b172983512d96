"""Tests for rararl_jax.agent.dqn: masked Huber TD loss and the update step."""

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rararl_jax.agent import (
    EnsembleQNetwork, Transition, bootstrap_heads, bootstrap_mask, init_agent, make_optimizer, masked_td_loss,
    maybe_sync_target, sync_target, update,
)

TRANSFORMS = [pytest.param(lambda f: f, id="eager"), pytest.param(jax.jit, id="jit")]
B, K, A, D = 16, 4, 3, 5
NET = EnsembleQNetwork(num_heads=K, num_actions=A, torso="mlp", mlp_features=(16,), hidden=16)


def _batch(seed=0):
    r = np.random.default_rng(seed)
    return Transition(
        obs=jnp.asarray(r.normal(size=(B, D)), jnp.float32),
        action=jnp.asarray(r.integers(0, A, B), jnp.int32),
        ret=jnp.asarray(r.normal(size=B) * 2, jnp.float32),
        discount=jnp.asarray(r.choice([0.0, 0.99, 0.99 ** 3], B), jnp.float32),
        next_obs=jnp.asarray(r.normal(size=(B, D)), jnp.float32),
        done=jnp.zeros(B, bool),
    )


def _agent(seed=0):
    opt = make_optimizer(1e-2)
    st = init_agent(jax.random.key(seed), NET, jnp.zeros((1, D)), opt)
    # distinct target params, so per-head targets are really exercised
    st = st.replace(target_params=NET.init(jax.random.key(seed + 100), jnp.zeros((1, D))))
    return st, opt


def _np_huber(x):
    ax = np.abs(x)
    return np.where(ax <= 1.0, 0.5 * x ** 2, ax - 0.5)


@pytest.mark.parametrize("tf", TRANSFORMS)
def test_loss_matches_numpy(tf):
    st, _ = _agent()
    batch = _batch()
    mask = bootstrap_mask(jax.random.key(3), B, K, 1.0, 2)
    loss, aux = tf(functools.partial(masked_td_loss, apply_fn=NET.apply))(
        st.params, st.target_params, batch=batch, mask=mask)
    q = np.asarray(NET.apply(st.params, batch.obs))
    qn = np.asarray(NET.apply(st.target_params, batch.next_obs))
    m = np.asarray(mask)
    q_sa = q[np.arange(B), :, np.asarray(batch.action)]  # [B, K]
    y = np.asarray(batch.ret)[:, None] + np.asarray(batch.discount)[:, None] * qn.max(-1)
    ref = (m * _np_huber(q_sa - y)).sum() / max(m.sum(), 1.0)
    assert float(loss) == pytest.approx(ref, rel=1e-5)
    assert float(aux["q_mean"]) == pytest.approx(q_sa.mean(), rel=1e-5, abs=1e-6)
    # an all-zero mask gives exactly zero loss and zero gradient
    zero = jnp.zeros((B, K))
    g = jax.grad(lambda p: masked_td_loss(p, st.target_params, NET.apply, batch, zero)[0])(st.params)
    assert float(masked_td_loss(st.params, st.target_params, NET.apply, batch, zero)[0]) == 0.0
    assert all(float(jnp.abs(x).max()) == 0.0 for x in jax.tree.leaves(g))


def test_head_bootstraps_from_own_target_head():
    st, _ = _agent()
    batch = _batch()
    only0 = jnp.zeros((B, K)).at[:, 0].set(1.0)
    # perturb the target of head 1 only: head-0 loss must not change
    tp = jax.tree.map(lambda x: x, st.target_params)
    tp["params"]["heads"]["bias"] = tp["params"]["heads"]["bias"].at[A:2 * A].add(5.0)
    l0 = masked_td_loss(st.params, st.target_params, NET.apply, batch, only0)[0]
    l1 = masked_td_loss(st.params, tp, NET.apply, batch, only0)[0]
    assert float(l0) == pytest.approx(float(l1), rel=1e-6)
    only1 = jnp.zeros((B, K)).at[:, 1].set(1.0)
    assert float(masked_td_loss(st.params, tp, NET.apply, batch, only1)[0]) != pytest.approx(
        float(masked_td_loss(st.params, st.target_params, NET.apply, batch, only1)[0]))


@pytest.mark.parametrize("tf", TRANSFORMS)
def test_update_lowers_loss_and_counts(tf):
    st, opt = _agent()
    batch = _batch()
    mask = jnp.ones((B, K))
    step = tf(functools.partial(update, apply_fn=NET.apply, optimizer=opt))
    loss0 = float(masked_td_loss(st.params, st.target_params, NET.apply, batch, mask)[0])
    for _ in range(5):
        st, info = step(st, batch, mask)
    loss1 = float(masked_td_loss(st.params, st.target_params, NET.apply, batch, mask)[0])
    assert loss1 < loss0
    assert int(st.num_updates) == 5
    assert set(info) == {"loss", "q_mean"}
    chex.assert_trees_all_equal_structs(st.params, st.target_params)


def test_two_agents_sequential_in_one_jit_no_retrace():
    (p, opt), (a, _) = _agent(0), _agent(1)
    batch, mask = _batch(), jnp.ones((B, K))

    @jax.jit
    @chex.assert_max_traces(n=1)
    def both(p, a, batch, mask):
        p, ip = update(p, batch, mask, NET.apply, opt)
        a, ia = update(a, batch, mask, NET.apply, opt)
        return p, a, ip["loss"], ia["loss"]

    p1, a1, lp, la = both(p, a, batch, mask)
    p2, a2, _, _ = both(p1, a1, batch, mask)
    assert int(p2.num_updates) == 2 and int(a2.num_updates) == 2
    assert float(lp) != float(la)


def test_lr_is_a_leaf_and_sync_target():
    st, opt = _agent()
    lr = st.opt_state.hyperparams["learning_rate"]
    assert float(lr) == pytest.approx(1e-2)
    st0 = st.replace(opt_state=st.opt_state._replace(hyperparams={**st.opt_state.hyperparams, "learning_rate": jnp.float32(0.0)}))
    st0b, _ = update(st0, _batch(), jnp.ones((B, K)), NET.apply, opt)
    chex.assert_trees_all_close(st0b.params, st0.params)  # lr 0: no change
    synced = sync_target(st)
    chex.assert_trees_all_equal(synced.target_params, st.params)
    kept = jax.jit(maybe_sync_target)(st, jnp.bool_(False))
    chex.assert_trees_all_equal(kept.target_params, st.target_params)
    chex.assert_trees_all_equal(jax.jit(maybe_sync_target)(st, jnp.bool_(True)).target_params, st.params)


def test_init_agent_seeds_differ_and_targets_equal():
    opt = make_optimizer()
    s0 = init_agent(jax.random.key(0), NET, jnp.zeros((1, D)), opt)
    s1 = init_agent(jax.random.key(1), NET, jnp.zeros((1, D)), opt)
    chex.assert_trees_all_equal(s0.params, s0.target_params)
    assert not np.allclose(s0.params["params"]["heads"]["kernel"], s1.params["params"]["heads"]["kernel"])
    assert int(s0.num_updates) == 0


@pytest.mark.parametrize("tf", TRANSFORMS)
def test_training_only_the_drawn_heads_is_the_full_masked_update(tf):
    """bootstrap_heads + heads=... computes only the m trained heads: the same loss, gradients and
    update as the [B, k] mask that is zero outside them (and the same draw as bootstrap_mask)."""
    st, opt = _agent()
    batch = _batch(1)
    key = jax.random.key(7)
    heads, counts = bootstrap_heads(key, B, K, 1.0, 2)
    mask = bootstrap_mask(key, B, K, 1.0, 2)
    assert heads.shape == (2,) and counts.shape == (B, 2) and bool(jnp.all(jnp.diff(heads) > 0))
    np.testing.assert_array_equal(np.asarray(mask)[:, np.asarray(heads)], np.asarray(counts))
    assert float(jnp.abs(mask).sum()) == float(counts.sum())
    loss = lambda p, m, h: masked_td_loss(p, st.target_params, NET.apply, batch, m, h)[0]  # noqa: E731
    full, g_full = tf(jax.value_and_grad(lambda p: loss(p, mask, None)))(st.params)
    sub, g_sub = tf(jax.value_and_grad(lambda p: loss(p, counts, heads)))(st.params)
    assert float(sub) == pytest.approx(float(full), rel=1e-6)
    chex.assert_trees_all_close(g_sub, g_full, rtol=1e-5, atol=1e-7)
    q = NET.apply(st.params, batch.obs)
    np.testing.assert_allclose(NET.apply(st.params, batch.obs, heads=heads), q[:, np.asarray(heads)], rtol=1e-6)
    a, _ = tf(lambda s_: update(s_, batch, mask, NET.apply, opt))(st)
    b, _ = tf(lambda s_: update(s_, batch, counts, NET.apply, opt, heads))(st)
    chex.assert_trees_all_close(a.params, b.params, rtol=1e-5, atol=1e-7)



def _adam_updates(opt, grads, params):
    state, out = opt.init(params), []
    for g in grads:
        u, state = opt.update(g, state, params)
        out.append(u["w"])
    return out


def test_max_grad_norm_clips_the_gradient_before_adam():
    """Clipped Adam on g is plain Adam on g scaled down to the bound; a bound above every norm
    changes nothing. (Adam's first step ignores the scale, so it takes two steps to tell.)"""
    params = {"w": jnp.zeros(3)}
    grads = [{"w": jnp.array([3.0, 4.0, 0.0])}, {"w": jnp.array([0.0, 0.3, 0.4])}]  # norms 5, 0.5
    scaled = [jax.tree.map(lambda x, g=g: x * min(1.0, 1.0 / float(jnp.linalg.norm(g["w"]))), g) for g in grads]
    clipped = _adam_updates(make_optimizer(1e-2, max_grad_norm=1.0), grads, params)
    np.testing.assert_allclose(clipped, _adam_updates(make_optimizer(1e-2), scaled, params), rtol=1e-6)
    plain = _adam_updates(make_optimizer(1e-2), grads, params)
    assert not np.allclose(clipped[1], plain[1])  # the bound did bite
    np.testing.assert_allclose(_adam_updates(make_optimizer(1e-2, max_grad_norm=10.0), grads, params), plain, rtol=1e-6)
