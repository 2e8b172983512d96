"""Tests for rararl_jax.agent.network.EnsembleQNetwork."""

import jax
import jax.extend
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


@pytest.mark.slow
def test_pixel_forward_shape_dtype_and_uint8_scaling():
    net = EnsembleQNetwork(num_heads=3)
    x = jax.random.randint(jax.random.key(1), (2, 84, 84, 12), 0, 256).astype(jnp.uint8)
    params = net.init(jax.random.key(0), x)
    q = jax.jit(net.apply)(params, x)
    assert q.shape == (2, 3, 9) and q.dtype == jnp.float32
    q_float = jax.jit(net.apply)(params, x.astype(jnp.float32) / 255.0)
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


def test_layer_norm_torso_normalises_before_each_relu():
    """layer_norm=True: a LayerNorm (scale 1, bias 0 at init) before the ReLU of every MLP layer and of the
    shared Dense; the output equals that recomputed by hand, and only some heads can be asked for."""
    net = EnsembleQNetwork(num_heads=3, num_actions=4, torso="mlp", mlp_features=(16,), hidden=8, layer_norm=True)
    x = jax.random.normal(jax.random.key(5), (6, 7))
    params = net.init(jax.random.key(0), x)
    p = params["params"]
    assert set(p["torso"]) == {"Dense_0", "LayerNorm_0"} and "shared_norm" in p

    def ln(h, scale, bias):
        h = (h - h.mean(-1, keepdims=True)) / np.sqrt(h.var(-1, keepdims=True) + 1e-6)
        return h * scale + bias

    t = p["torso"]
    h = np.maximum(ln(x @ t["Dense_0"]["kernel"] + t["Dense_0"]["bias"], t["LayerNorm_0"]["scale"],
                      t["LayerNorm_0"]["bias"]), 0)
    h = np.maximum(ln(h @ p["shared"]["kernel"] + p["shared"]["bias"], p["shared_norm"]["scale"],
                      p["shared_norm"]["bias"]), 0)
    ref = (h @ p["heads"]["kernel"] + p["heads"]["bias"]).reshape(6, 3, 4)
    np.testing.assert_allclose(np.asarray(net.apply(params, x)), ref, rtol=1e-4, atol=1e-5)
    sub = net.apply(params, x, heads=jnp.array([2, 0]))
    np.testing.assert_allclose(np.asarray(sub), ref[:, [2, 0]], rtol=1e-4, atol=1e-5)
    plain = EnsembleQNetwork(num_heads=3, num_actions=4, torso="mlp", mlp_features=(16,), hidden=8)
    assert "shared_norm" not in plain.init(jax.random.key(0), x)["params"]


@pytest.mark.parametrize("head_hidden", [0, 5])
@pytest.mark.parametrize("dueling", [False, True])
def test_dueling_and_per_head_hidden_layers_match_a_hand_computation(dueling, head_hidden):
    """dueling: Q^i = V^i + A^i - mean_a A^i per head; head_hidden: each head's own Dense + ReLU
    (its own slice of one batched kernel) before its outputs; a head subset equals those heads of the whole."""
    net = EnsembleQNetwork(num_heads=3, num_actions=4, torso="mlp", mlp_features=(6,), hidden=8,
                           dueling=dueling, head_hidden=head_hidden)
    x = jax.random.normal(jax.random.key(7), (5, 7))
    params = net.init(jax.random.key(0), x)
    p = params["params"]
    assert ("value" in p) == dueling and ("head_hidden" in p) == bool(head_hidden)
    h = np.maximum(x @ p["torso"]["Dense_0"]["kernel"] + p["torso"]["Dense_0"]["bias"], 0)
    h = np.maximum(h @ p["shared"]["kernel"] + p["shared"]["bias"], 0)
    ref = np.zeros((5, 3, 4))
    for i in range(3):
        hi = h
        if head_hidden:
            w, b = np.asarray(p["head_hidden"]["kernel"]), np.asarray(p["head_hidden"]["bias"])
            hi = np.maximum(h @ w[:, i * 5:(i + 1) * 5] + b[i * 5:(i + 1) * 5], 0)
        w, b = np.asarray(p["heads"]["kernel"]), np.asarray(p["heads"]["bias"])
        qi = hi @ w[:, i * 4:(i + 1) * 4] + b[i * 4:(i + 1) * 4]
        if dueling:
            v = hi @ np.asarray(p["value"]["kernel"])[:, i:i + 1] + np.asarray(p["value"]["bias"])[i]
            qi = v + qi - qi.mean(-1, keepdims=True)
        ref[:, i] = qi
    np.testing.assert_allclose(np.asarray(net.apply(params, x)), ref, rtol=1e-4, atol=1e-5)
    sub = net.apply(params, x, heads=jnp.array([2, 0]))
    np.testing.assert_allclose(np.asarray(sub), ref[:, [2, 0]], rtol=1e-4, atol=1e-5)


def test_bad_torso_and_rank():
    with pytest.raises(ValueError, match="torso"):
        EnsembleQNetwork(2, torso="resnet").init(jax.random.key(0), jnp.zeros((1, 4)))
    with pytest.raises(AssertionError):
        EnsembleQNetwork(2, torso="mlp").init(jax.random.key(0), jnp.zeros((1, 4, 4)))


# --- conv formulations (conv_impl) -------------------------------------------------


def test_default_conv_impl_is_dot_on_cpu():
    from rararl_jax.agent.network import default_conv_impl

    assert default_conv_impl() == ("dot" if jax.default_backend() == "cpu" else "lax")


@pytest.mark.parametrize("impl", ["dot"])
def test_conv_impls_same_params_outputs_and_grads(impl):
    x = jax.random.randint(jax.random.key(3), (2, 84, 84, 12), 0, 256).astype(jnp.uint8)
    ref, alt = EnsembleQNetwork(num_heads=10, conv_impl="lax"), EnsembleQNetwork(num_heads=10, conv_impl=impl)
    p_ref, p_alt = ref.init(jax.random.key(0), x), alt.init(jax.random.key(0), x)
    # same names, shapes and initial values: params are interchangeable
    assert jax.tree.structure(p_ref) == jax.tree.structure(p_alt)
    for a, b in zip(jax.tree.leaves(p_ref), jax.tree.leaves(p_alt)):
        assert a.shape == b.shape
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert _count(p_alt) == 1_746_682
    # non-zero biases so the bias path is checked too
    params = jax.tree.map(lambda v: v + 0.01 * jnp.ones_like(v), p_ref)
    q_ref, q_alt = jax.jit(ref.apply)(params, x), jax.jit(alt.apply)(params, x)
    np.testing.assert_allclose(np.asarray(q_alt), np.asarray(q_ref), rtol=1e-4, atol=1e-5)
    w = jax.random.normal(jax.random.key(4), q_ref.shape)
    g_ref = jax.jit(jax.grad(lambda p: jnp.sum(w * ref.apply(p, x))))(params)
    g_alt = jax.jit(jax.grad(lambda p: jnp.sum(w * alt.apply(p, x))))(params)
    for a, b in zip(jax.tree.leaves(g_ref), jax.tree.leaves(g_alt)):
        scale = float(np.abs(np.asarray(a)).max()) + 1e-12
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-4, atol=1e-5 * scale)


@pytest.mark.parametrize("shape,k,s,c,o", [((2, 20, 20, 32), 4, 2, 32, 64), ((1, 9, 11, 5), 3, 1, 5, 7),
                                           ((1, 23, 22, 3), 4, 4, 3, 2)])
def test_conv_valid_dot_matches_lax_conv(shape, k, s, c, o):
    from rararl_jax.agent.conv_cpu import conv_valid_dot

    x = jax.random.normal(jax.random.key(5), shape)
    w = jax.random.normal(jax.random.key(6), (k, k, c, o))
    ref = jax.lax.conv_general_dilated(x, w, (s, s), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC"))
    out = conv_valid_dot(x, w, s)
    assert out.shape == ref.shape
    np.testing.assert_allclose(np.asarray(out), np.asarray(ref), rtol=1e-4, atol=1e-4)
    # Gradients wrt input and kernel.
    cot = jax.random.normal(jax.random.key(7), ref.shape)
    lax_conv = lambda x, w: jax.lax.conv_general_dilated(  # noqa: E731
        x, w, (s, s), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC"))
    g_ref = jax.grad(lambda x, w: jnp.sum(cot * lax_conv(x, w)), argnums=(0, 1))(x, w)
    g_alt = jax.grad(lambda x, w: jnp.sum(cot * conv_valid_dot(x, w, s)), argnums=(0, 1))(x, w)
    for a, b in zip(g_ref, g_alt):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-4, atol=1e-4)


def test_dot_impl_has_no_convolution_hlo():
    net = EnsembleQNetwork(num_heads=2, conv_impl="dot")
    x = jnp.zeros((1, 84, 84, 12), jnp.uint8)
    params = jax.eval_shape(net.init, jax.random.key(0), x)
    hlo = jax.jit(jax.grad(lambda p: jnp.sum(net.apply(p, x)))).lower(params).as_text()
    assert "convolution" not in hlo
    with pytest.raises(ValueError, match="conv_impl"):
        EnsembleQNetwork(2, conv_impl="fft").init(jax.random.key(0), x)


@pytest.mark.parametrize("hw,out_hw", [((24, 28), (5, 6)), ((28, 36), (6, 8))])  # odd / even output (2x2 blocks)
def test_u8_conv_relu_matches_lax_conv_and_its_grads(hw, out_hw):
    from rararl_jax.agent.conv_cpu import u8_conv_relu

    x = jax.random.randint(jax.random.key(8), (2, *hw, 3), 0, 256).astype(jnp.uint8)
    w = jax.random.normal(jax.random.key(9), (8, 8, 3, 5))
    b = jax.random.normal(jax.random.key(10), (5,))  # some outputs negative: the ReLU mask matters

    def ref(w, b):
        y = jax.lax.conv_general_dilated(x.astype(jnp.float32) / 255.0, w, (4, 4), "VALID",
                                         dimension_numbers=("NHWC", "HWIO", "NHWC"))
        return jax.nn.relu(y + b)

    out, want = jax.jit(u8_conv_relu, static_argnums=3)(x, w, b, 4), ref(w, b)
    assert out.shape == want.shape == (2, *out_hw, 5)
    assert 0 < float(jnp.mean(want > 0)) < 1
    np.testing.assert_allclose(np.asarray(out), np.asarray(want), rtol=1e-4, atol=1e-5)
    cot = jax.random.normal(jax.random.key(11), want.shape)
    g_want = jax.grad(lambda w, b: jnp.sum(cot * ref(w, b)), argnums=(0, 1))(w, b)
    g_out = jax.jit(jax.grad(lambda w, b: jnp.sum(cot * u8_conv_relu(x, w, b, 4)), argnums=(0, 1)))(w, b)
    for a, g in zip(g_want, g_out):
        np.testing.assert_allclose(np.asarray(g), np.asarray(a), rtol=1e-4, atol=1e-4)


def _has_cond(jaxpr) -> bool:
    """Whether a ``cond`` primitive appears anywhere in a (closed) jaxpr."""
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "cond":
            return True
        for sub in jax.extend.core.jaxprs_in_params(eqn.params):
            if _has_cond(sub):
                return True
    return False


def test_u8_conv_relu_under_vmap_keeps_its_materialising_cond():
    # The first layer's output goes through a conditional so that XLA writes it
    # once (conv_cpu._materialised). Under vmap (a seed sweep batches params and
    # frames) its predicate must stay unbatched: a batched one turns the cond
    # into a select of both branches. Values and grads equal the per-item ones.
    from rararl_jax.agent.conv_cpu import _materialised, u8_conv_relu

    x = jax.random.randint(jax.random.key(12), (2, 3, 2, 24, 28, 3), 0, 256).astype(jnp.uint8)
    w = jax.random.normal(jax.random.key(13), (2, 8, 8, 3, 5))
    b = jax.random.normal(jax.random.key(14), (2, 5))
    layer = lambda x, w, b: u8_conv_relu(x, w, b, 4)  # noqa: E731
    per_seed = jax.vmap(layer)  # params and frames batched over seeds
    nested = jax.vmap(jax.vmap(layer, in_axes=(0, None, None)))  # seeds x env sets
    assert _has_cond(jax.make_jaxpr(layer)(x[0, 0], w[0], b[0]).jaxpr)
    assert _has_cond(jax.make_jaxpr(per_seed)(x[:, 0], w, b).jaxpr)
    assert _has_cond(jax.make_jaxpr(nested)(x, w, b).jaxpr)
    got = jax.jit(nested)(x, w, b)
    for i in range(2):
        for j in range(3):
            # atol: float32 sums of 192 products, outputs up to ~20; jaxlib 0.12.1 orders the
            # batched sum differently (max difference 2.9e-6, about one ulp at that scale).
            np.testing.assert_allclose(np.asarray(got[i, j]), np.asarray(layer(x[i, j], w[i], b[i])),
                                       rtol=1e-5, atol=2e-5)
    loss = lambda w, b, x: jnp.sum(jnp.sin(layer(x, w, b)))  # noqa: E731
    g = jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1))))(w, b, x[:, 0])
    for i in range(2):
        for a, want in zip(g, jax.grad(loss, argnums=(0, 1))(w[i], b[i], x[i, 0])):
            np.testing.assert_allclose(np.asarray(a[i]), np.asarray(want), rtol=1e-4, atol=1e-5)
    # The helper itself: a broadcast (unbatched) argument mixed with a batched one.
    y, c = jnp.arange(6.0).reshape(2, 3), jnp.ones(3)
    out = jax.vmap(lambda y: _materialised(lambda y, c: y * c + 1, y, c))(y)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(y * c + 1))
