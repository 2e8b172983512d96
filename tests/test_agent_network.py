"""Tests for rararl_jax.agent.network.EnsembleQNetwork."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rararl_jax.agent import EnsembleQNetwork


def _count(params):
    return sum(int(np.prod(x.shape)) for x in jax.tree.leaves(params))


def test_pixel_param_count_k10():
    net = EnsembleQNetwork(num_heads=10)
    params = jax.eval_shape(net.init, jax.random.key(0), jnp.zeros((1, 84, 84, 12), jnp.uint8))
    assert _count(params) == 1_746_682
    shapes = jax.tree.map(lambda x: x.shape, params)["params"]
    assert shapes["shared"]["kernel"] == (3136, 512)
    assert shapes["heads"]["kernel"] == (512, 90)


def test_pixel_forward_shape_dtype_and_uint8_scaling():
    net = EnsembleQNetwork(num_heads=3)
    x = jax.random.randint(jax.random.key(1), (2, 84, 84, 12), 0, 256).astype(jnp.uint8)
    params = net.init(jax.random.key(0), x)
    q = jax.jit(net.apply)(params, x)
    assert q.shape == (2, 3, 9) and q.dtype == jnp.float32
    q_float = net.apply(params, x.astype(jnp.float32) / 255.0)
    np.testing.assert_allclose(np.asarray(q), np.asarray(q_float), rtol=1e-5, atol=1e-5)
    # heads differ (independently initialised slices of the batched Dense)
    assert not np.allclose(q[:, 0], q[:, 1])


def test_mlp_forward_and_batched_heads_equal_separate_heads():
    net = EnsembleQNetwork(num_heads=4, num_actions=5, torso="mlp", mlp_features=(16, 8), hidden=12)
    x = jax.random.normal(jax.random.key(2), (7, 6))
    params = net.init(jax.random.key(0), x)
    q = net.apply(params, x)
    assert q.shape == (7, 4, 5) and q.dtype == jnp.float32
    p = params["params"]
    h = x
    for name in ("Dense_0", "Dense_1"):
        h = np.maximum(h @ p["torso"][name]["kernel"] + p["torso"][name]["bias"], 0)
    h = np.maximum(h @ p["shared"]["kernel"] + p["shared"]["bias"], 0)
    w, b = np.asarray(p["heads"]["kernel"]), np.asarray(p["heads"]["bias"])
    for i in range(4):  # head i = columns [i*A, (i+1)*A) of the batched Dense
        qi = h @ w[:, i * 5:(i + 1) * 5] + b[i * 5:(i + 1) * 5]
        np.testing.assert_allclose(np.asarray(q[:, i]), qi, rtol=1e-5, atol=1e-5)


def test_bad_torso_and_rank():
    with pytest.raises(ValueError, match="torso"):
        EnsembleQNetwork(2, torso="resnet").init(jax.random.key(0), jnp.zeros((1, 4)))
    with pytest.raises(AssertionError):
        EnsembleQNetwork(2, torso="mlp").init(jax.random.key(0), jnp.zeros((1, 4, 4)))
