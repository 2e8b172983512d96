"""Ensemble Q-network: Nature-DQN (or MLP) torso, shared Dense, k heads.

Paper Fig. 2: an 84x84x12 stack of four RGB frames goes through three
convolutions to a 3136-vector, a Dense 512, and is then copied to ``k``
branches, each a Dense producing ``Q^i(s, .)``. The ``k`` heads are computed
in one batched op: a single ``Dense(k * A)`` reshaped to ``[B, k, A]``, which
is mathematically identical to ``k`` separate Dense(A) heads on the shared
512-vector.

Output axis order: ``[batch, head, action]``.
"""

from __future__ import annotations

import functools
from typing import Callable, Sequence

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp

from rararl_jax._batching import broadcast_unbatched

TORSOS = ("nature", "mlp")
CONV_IMPLS = ("lax", "dot", "im2col")


@jax.custom_vjp
def _matmul(x: jax.Array, w: jax.Array) -> jax.Array:
    """``x [M, K] @ w [K, N]`` whose backward is two plain dots.

    Autodiff of the output-taps conv leaves XLA:CPU a weight-gradient dot in a
    transposed layout that misses its fast dot path (about 3x slower); the
    hand-written backward keeps both gradient dots on it.
    """
    return jnp.dot(x, w)


def _matmul_fwd(x, w):
    return jnp.dot(x, w), (x, w)


def _matmul_bwd(res, dy):
    x, w = res
    return jnp.dot(dy, w.T), jnp.dot(x.T, dy)


_matmul.defvjp(_matmul_fwd, _matmul_bwd)


def _space_to_depth(x: jax.Array, s: int, rows: int, cols: int) -> jax.Array:
    """``[B, H, W, C] -> [B, rows, cols, s*s*C]``: non-overlapping s x s blocks as channels."""
    b, c = x.shape[0], x.shape[-1]
    x = x[:, : rows * s, : cols * s, :]
    return x.reshape(b, rows, s, cols, s, c).transpose(0, 1, 3, 2, 4, 5).reshape(b, rows, cols, s * s * c)


def _space_to_depth_t(obs: jax.Array, s: int, rows: int, cols: int) -> jax.Array:
    """float32 ``[s*s*C, B*rows*cols]``: :func:`_space_to_depth` of uint8 frames, scaled and transposed."""
    b, c = obs.shape[0], obs.shape[-1]
    x = obs[:, : rows * s, : cols * s, :].reshape(b, rows, s, cols, s, c).transpose(2, 4, 5, 0, 1, 3)
    return x.reshape(s * s * c, b * rows * cols).astype(jnp.float32) / 255.0


def _kernel_space_to_depth(kernel: jax.Array, s: int) -> jax.Array:
    """``[kh, kw, C, O] -> [kh/s, kw/s, s*s*C, O]``: the kernel of the stride-1 conv on space-to-depth input."""
    kh, kw, c, o = kernel.shape
    th, tw = kh // s, kw // s
    return kernel.reshape(th, s, tw, s, c, o).transpose(0, 2, 1, 3, 4, 5).reshape(th, tw, s * s * c, o)


def _taps_matrix(kernel: jax.Array, s: int) -> jax.Array:
    """``[kh, kw, C, O]`` kernel -> ``[s*s*C, taps*O]``: every tap's space-to-depth matrix side by side."""
    k = _kernel_space_to_depth(kernel, s)
    th, tw, cc, o = k.shape
    return k.transpose(2, 0, 1, 3).reshape(cc, th * tw * o)


def _sum_shifted_taps(y: jax.Array, oh: int, ow: int, init=None) -> jax.Array:
    """``sum_t y[:, i_t : i_t + oh, j_t : j_t + ow, t]`` over the taps (row-major) of
    an output-taps product ``y`` [B, H', W', taps, O], starting from ``init``."""
    th, tw = y.shape[1] - oh + 1, y.shape[2] - ow + 1
    out = init
    for t, (i, j) in enumerate((i, j) for i in range(th) for j in range(tw)):
        part = y[:, i : i + oh, j : j + ow, t, :]
        out = part if out is None else out + part
    return out


def conv_valid_dot(x: jax.Array, kernel: jax.Array, stride: int, im2col: bool = False,
                   out_taps: bool = False) -> jax.Array:
    """VALID NHWC/HWIO convolution written without any convolution HLO.

    ``stride > 1`` is folded away by space-to-depth: the input is cropped to
    the rows/cols the conv reads, reshaped ``[B, H/s, s, W/s, s, C] ->
    [B, H/s, W/s, s*s*C]`` and the kernel ``[kh, kw, C, O] -> [kh/s, kw/s,
    s*s*C, O]``, which turns it into a stride-1 conv with a (kh/s) x (kw/s)
    kernel. That conv is the sum over kernel taps of a shifted slice of the
    input times the tap's ``[s*s*C, O]`` matrix (``im2col=False``), or one dot
    with the taps' slices concatenated on the channel axis (``im2col=True``),
    or (``out_taps=True``) one dot of the whole input with every tap's matrix
    side by side, ``[B*H'*W', s*s*C] x [s*s*C, taps*O]``, followed by the sum
    of shifted slices of its output. ``out_taps`` suits the first Nature layer
    (O = 32, so per-tap dots are thin; N becomes 4 * 32). Same math as
    ``lax.conv_general_dilated(x, kernel, (s, s), "VALID")`` up to float
    summation order.

    Args:
      x: float [B, H, W, C].
      kernel: float [kh, kw, C, O]; ``kh % stride == kw % stride == 0``.
      stride: the conv stride (same on both axes).
      im2col: concatenate the taps' slices and do one dot instead of a sum of dots.
      out_taps: one dot with the taps stacked on the output axis, then shifted sums.

    Returns:
      float [B, (H - kh) // s + 1, (W - kw) // s + 1, O].
    """
    kh, kw, _, o = kernel.shape
    s = stride
    if kh % s or kw % s:
        raise ValueError(f"kernel {kh}x{kw} is not a multiple of stride {s}")
    _, h, w, _ = x.shape
    oh, ow = (h - kh) // s + 1, (w - kw) // s + 1
    th, tw = kh // s, kw // s  # kernel taps after space-to-depth
    if out_taps:
        if s > 1:
            x = _space_to_depth(x, s, oh - 1 + th, ow - 1 + tw)
        b, hh, ww, cc = x.shape
        y = _matmul(x.reshape(-1, cc), _taps_matrix(kernel, s)).reshape(b, hh, ww, th * tw, o)
        return _sum_shifted_taps(y, oh, ow)
    if s > 1:
        x = _space_to_depth(x, s, oh - 1 + th, ow - 1 + tw)  # the rows/cols the conv reads
        kernel = _kernel_space_to_depth(kernel, s)
    taps = [(i, j) for i in range(th) for j in range(tw)]
    if im2col:
        patches = jnp.concatenate([x[:, i : i + oh, j : j + ow, :] for i, j in taps], axis=-1)
        return jnp.dot(patches, kernel.reshape(-1, o))
    out = None
    for i, j in taps:
        y = jnp.dot(x[:, i : i + oh, j : j + ow, :], kernel[i, j])
        out = y if out is None else out + y
    return out


def _u8_conv_relu_forward(obs, kernel, bias, stride):
    b, h, w, _ = obs.shape
    kh, kw, _, o = kernel.shape
    oh, ow = (h - kh) // stride + 1, (w - kw) // stride + 1
    th, tw = kh // stride, kw // stride
    x = _space_to_depth(obs, stride, oh - 1 + th, ow - 1 + tw).astype(jnp.float32) / 255.0
    x = x.reshape(-1, x.shape[-1])  # [B*H'*W', s*s*C]
    y = jnp.dot(x, _taps_matrix(kernel, stride)).reshape(b, oh - 1 + th, ow - 1 + tw, th * tw, o)
    # Written once, in 2x2 blocks: the next Nature layer (stride 2) reads it as
    # space-to-depth, so its tap slices become plain row slices of this buffer.
    q = 2 if oh % 2 == 0 and ow % 2 == 0 else 1
    z = _materialised(
        lambda y, bias: _space_to_depth(jax.nn.relu(_sum_shifted_taps(y, oh, ow, init=bias)), q, oh // q, ow // q),
        y, bias)  # [B, oh/q, ow/q, q*q*O]
    return z.reshape(b, oh // q, ow // q, q, q, o).transpose(0, 1, 3, 2, 4, 5).reshape(b, oh, ow, o)


def _materialised(f: Callable[..., jax.Array], *args: jax.Array) -> jax.Array:
    """``f(*args)``, written to memory once instead of fused into each consumer.

    XLA:CPU fuses a cheap elementwise producer into every consumer, so a value
    read by several fusions (here the first layer's four-tap sum, read by each
    of the next layer's tap slices and by the backward's ReLU mask) is
    recomputed in each of them. A conditional's branch is a separate
    computation whose result is materialised: both branches are ``f``, and the
    predicate (an element of the input compared with itself, opaque to XLA)
    only keeps the conditional from being folded away. Under ``vmap`` the
    predicate stays unbatched (``custom_vmap``), so the conditional is not
    turned into a select of both branches; nested ``vmap`` recurses.
    """

    @jax.custom_batching.custom_vmap
    def run(*a):
        first = jnp.ravel(a[0])[0]
        return jax.lax.cond(first == first, f, f, *a)

    @run.def_vmap
    def _run_batched(axis_size, in_batched, *a):
        return _materialised(jax.vmap(f), *broadcast_unbatched(axis_size, in_batched, a)), True

    return run(*args)


@functools.partial(jax.custom_vjp, nondiff_argnums=(3,))
def u8_conv_relu(obs: jax.Array, kernel: jax.Array, bias: jax.Array, stride: int) -> jax.Array:
    """``relu(conv(obs / 255, kernel) + bias)`` for uint8 ``obs``, VALID, as one output-taps dot.

    The Nature torso's first layer on XLA:CPU (see :func:`conv_valid_dot`,
    ``out_taps``): the uint8 frames are space-to-depth'd and scaled in one
    pass, multiplied by every tap's matrix at once and the taps' shifted
    outputs summed. The hand-written backward keeps the ReLU output as its
    residual, so the pre-activation is not recomputed, takes the bias gradient
    from the masked output gradient as a dot with ones, and computes the
    kernel gradient as one plain dot ``x^T dY`` with ``x^T`` rebuilt from the
    uint8 frames (the residual); the uint8 input has no gradient. Plain
    autodiff of the same forward recomputed the four-tap sum inside a slow
    reduction for the bias gradient (about 3.4 ms of a 27 ms forward+backward
    at batch 32).

    Args:
      obs: uint8 [B, H, W, C].
      kernel: float32 [kh, kw, C, O], ``kh % stride == kw % stride == 0``.
      bias: float32 [O].
      stride: conv stride (static).

    Returns:
      float32 [B, (H - kh) // stride + 1, (W - kw) // stride + 1, O].
    """
    return _u8_conv_relu_forward(obs, kernel, bias, stride)


def _u8_conv_relu_fwd(obs, kernel, bias, stride):
    out = _u8_conv_relu_forward(obs, kernel, bias, stride)
    return out, (obs, out, kernel)  # the uint8 frames, not the 4x larger float x


def _u8_conv_relu_bwd(stride, res, dout):
    obs, out, kernel = res
    kh, kw, _, o = kernel.shape
    th, tw = kh // stride, kw // stride
    dpre = jnp.where(out > 0, dout, 0.0)  # [B, oh, ow, O]
    pads = [jnp.pad(dpre, ((0, 0), (i, th - 1 - i), (j, tw - 1 - j), (0, 0)))
            for i in range(th) for j in range(tw)]
    dy = jnp.stack(pads, axis=3).reshape(-1, th * tw * o)  # [B*H'*W', taps*O]
    _, taps_vjp = jax.vjp(lambda k: _taps_matrix(k, stride), kernel)
    # dW = x^T dY with x^T built directly from the uint8 frames: contracting the
    # stored x on its leading axis missed XLA:CPU's fast (YNN) dot path (Eigen,
    # ~2x slower), and XLA folds a plain transpose of x back into that dot.
    x_t = _space_to_depth_t(obs, stride, dpre.shape[1] - 1 + th, dpre.shape[2] - 1 + tw)
    (dkernel,) = taps_vjp(jnp.dot(x_t, dy))
    # The bias gradient as a dot with ones: XLA:CPU's reduction over the
    # [B*oh*ow] major axis took ~3.5 ms here, the dot ~0.1 ms.
    dbias = jnp.dot(jnp.ones((1, dpre.size // o), dpre.dtype), dpre.reshape(-1, o))[0]
    return None, dkernel, dbias


u8_conv_relu.defvjp(_u8_conv_relu_fwd, _u8_conv_relu_bwd)


class DotConv(nn.Module):
    """VALID conv with ``nn.Conv``'s parameters (``kernel [kh, kw, C, O]``,
    ``bias [O]``, same initialisers) computed by :func:`conv_valid_dot`."""

    features: int
    kernel_size: tuple[int, int]
    stride: int = 1
    im2col: bool = False
    out_taps: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """float [B, H, W, C] -> conv + bias; uint8 input (``out_taps`` only) -> :func:`u8_conv_relu`."""
        kernel = self.param(
            "kernel", nn.initializers.lecun_normal(),
            (*self.kernel_size, x.shape[-1], self.features), jnp.float32,
        )
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,), jnp.float32)
        if x.dtype == jnp.uint8:
            if not self.out_taps:
                raise ValueError("uint8 input is only taken by the out_taps layer")
            return u8_conv_relu(x, kernel, bias, self.stride)  # scaled by 1/255, ReLU applied
        return conv_valid_dot(x, kernel, self.stride, self.im2col, self.out_taps) + bias


def default_conv_impl() -> str:
    """``"dot"`` on CPU, ``"lax"`` elsewhere (see :class:`NatureTorso`)."""
    return "dot" if jax.default_backend() == "cpu" else "lax"


class NatureTorso(nn.Module):
    """Nature-DQN convolutions (Mnih et al. 2015): uint8 NHWC -> [B, 3136].

    Attributes:
      conv_impl: ``"lax"`` (``nn.Conv``, convolution HLOs), ``"dot"``
        (:func:`conv_valid_dot`: space-to-depth + shifted slices + dots, no
        convolution HLO; the first layer as one output-taps dot), ``"im2col"`` (same, one dot on concatenated
        patches) or ``None`` = :func:`default_conv_impl`. All give the same
        parameters (names ``Conv_0..2``, shapes of ``nn.Conv``) and the same
        outputs/gradients up to float rounding, so params are interchangeable.

        Why ``"dot"`` is the CPU default: the trainer runs its updates inside
        ``lax.scan`` (an inner scan under ``lax.cond`` inside the chunk scan),
        i.e. inside an XLA while loop, and XLA:CPU (jaxlib 0.10.2) runs
        convolution HLOs there ~20x slower than at the top level of a jitted
        call (jax-ml/jax#12868-like). Measured with
        ``benchmarks/conv_in_loop.py`` (2-core Xeon, load 2.4-4.6, updates/s,
        batch 32, k = 10; docs/perf_conv_loop.md):

        ========  ==========  ====  ==========================
        impl      standalone  scan  scan of cond(scan) (train)
        ========  ==========  ====  ==========================
        lax       13.3        0.6   0.5
        dot       7.1         10.5  10.9
        im2col    6.3         10.2  11.1
        ========  ==========  ====  ==========================

        So ``"dot"`` is ~20x faster in the trainer's loop (0.8x of the
        standalone ``lax`` update) but ~2x slower for a standalone jitted
        update; pass ``conv_impl="lax"`` for code that calls the update
        outside a loop on CPU. Unrolling the inner scan does not help while the
        outer scan is a loop, and no XLA flag tried fixed it. On GPU
        (cuDNN) the default stays ``"lax"``.
    """

    conv_impl: str | None = None

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """Args: x uint8/float [B, 84, 84, C] (uint8 is scaled by 1/255)."""
        impl = self.conv_impl or default_conv_impl()
        if impl not in CONV_IMPLS:
            raise ValueError(f"conv_impl must be one of {CONV_IMPLS}, got {impl!r}")
        # impl "dot" takes uint8 frames straight into its first layer (u8_conv_relu:
        # scaling, space-to-depth, conv, bias and ReLU with a hand-written backward).
        fused_first = impl == "dot" and x.dtype == jnp.uint8
        if x.dtype == jnp.uint8 and not fused_first:
            x = x.astype(jnp.float32) / 255.0
        if not fused_first:
            x = x.astype(jnp.float32)
        for i, (f, k, s) in enumerate(((32, 8, 4), (64, 4, 2), (64, 3, 1))):
            if impl == "lax":
                conv = nn.Conv(f, (k, k), strides=(s, s), padding="VALID", name=f"Conv_{i}")
            else:
                # The first layer (O = 32) as one output-taps dot: see conv_valid_dot.
                conv = DotConv(f, (k, k), s, im2col=impl == "im2col", out_taps=impl == "dot" and i == 0,
                               name=f"Conv_{i}")
            x = conv(x) if (fused_first and i == 0) else nn.relu(conv(x))
        return x.reshape((x.shape[0], -1))  # [B, 7*7*64 = 3136]


class MLPTorso(nn.Module):
    """ReLU MLP for float32 state vectors [B, D]."""

    features: Sequence[int] = (256, 256)

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """Args: x float [B, D]. Returns [B, features[-1]]."""
        x = x.astype(jnp.float32)
        for f in self.features:
            x = nn.relu(nn.Dense(f)(x))
        return x


class EnsembleQNetwork(nn.Module):
    """k-head ensemble Q-network (paper Fig. 2; ``dqn`` is k = 1).

    Attributes:
      num_heads: ensemble size k.
      num_actions: A (9 for the driving env).
      torso: ``"nature"`` (pixels, uint8 [B, 84, 84, 12]) or ``"mlp"``
        (state vectors, float32 [B, D]).
      mlp_features: hidden sizes of the MLP torso.
      hidden: width of the shared Dense after the torso (512 in the paper).
      conv_impl: conv formulation of the Nature torso, see
        :class:`NatureTorso` (``None``: ``"dot"`` on CPU, ``"lax"`` else).
    """

    num_heads: int
    num_actions: int = 9
    torso: str = "nature"
    mlp_features: Sequence[int] = (256, 256)
    hidden: int = 512
    conv_impl: str | None = None

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        """Q-values of every head.

        Args:
          obs: uint8 [B, H, W, C] pixels (``torso="nature"``) or float32
            [B, D] states (``torso="mlp"``).

        Returns:
          float32 [B, k, A]: ``q[b, i, a] = Q^i(s_b, a)``.
        """
        if self.torso == "nature":
            chex.assert_rank(obs, 4)
            h = NatureTorso(self.conv_impl, name="torso")(obs)
        elif self.torso == "mlp":
            chex.assert_rank(obs, 2)
            h = MLPTorso(tuple(self.mlp_features), name="torso")(obs)
        else:
            raise ValueError(f"torso must be one of {TORSOS}, got {self.torso!r}")
        h = nn.relu(nn.Dense(self.hidden, name="shared")(h))
        q = nn.Dense(self.num_heads * self.num_actions, name="heads")(h)
        return q.reshape((q.shape[0], self.num_heads, self.num_actions))  # [B, k, A]
