"""Convolutions written as matrix products, for XLA:CPU (the Nature torso's ``conv_impl="dot"``).

XLA:CPU runs convolution HLOs inside a while loop (the trainer's scan) far
slower than at the top level of a program, so on CPU the Nature torso's
convolutions are written without any convolution HLO (docs/perf_conv_loop.md
has the measurements, docs/perf_update.md the history of the first layer):

* :func:`conv_valid_dot`: a VALID convolution as space-to-depth plus one
  ``jnp.dot`` per kernel tap, summed (the second and third layers);
* :func:`u8_conv_relu`: the first layer on uint8 frames as one output-taps dot
  with a hand-written backward, its output materialised once;
* :class:`DotConv`: a flax module with ``nn.Conv``'s parameters that calls them.

All match ``lax.conv_general_dilated`` up to float summation order
(tests/test_agent_network.py).
"""

from __future__ import annotations

import functools
from typing import Callable

import flax.linen as nn
import jax
import jax.numpy as jnp

from rararl_jax._batching import broadcast_unbatched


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


def conv_valid_dot(x: jax.Array, kernel: jax.Array, stride: int) -> jax.Array:
    """VALID NHWC/HWIO convolution written without any convolution HLO.

    ``stride > 1`` is folded away by space-to-depth: the input is cropped to
    the rows/cols the conv reads, reshaped ``[B, H/s, s, W/s, s, C] ->
    [B, H/s, W/s, s*s*C]`` and the kernel ``[kh, kw, C, O] -> [kh/s, kw/s,
    s*s*C, O]``, which turns it into a stride-1 conv with a (kh/s) x (kw/s)
    kernel: the sum over kernel taps of a shifted slice of the input times the
    tap's ``[s*s*C, O]`` matrix. Same math as
    ``lax.conv_general_dilated(x, kernel, (s, s), "VALID")`` up to float
    summation order.

    Args:
      x: float [B, H, W, C].
      kernel: float [kh, kw, C, O]; ``kh % stride == kw % stride == 0``.
      stride: the conv stride (same on both axes).

    Returns:
      float [B, (H - kh) // s + 1, (W - kw) // s + 1, O].
    """
    kh, kw, _, _ = kernel.shape
    s = stride
    if kh % s or kw % s:
        raise ValueError(f"kernel {kh}x{kw} is not a multiple of stride {s}")
    _, h, w, _ = x.shape
    oh, ow = (h - kh) // s + 1, (w - kw) // s + 1
    th, tw = kh // s, kw // s  # kernel taps after space-to-depth
    if s > 1:
        x = _space_to_depth(x, s, oh - 1 + th, ow - 1 + tw)  # the rows/cols the conv reads
        kernel = _kernel_space_to_depth(kernel, s)
    out = None
    for i, j in ((i, j) for i in range(th) for j in range(tw)):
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

    The Nature torso's first layer on XLA:CPU: the uint8 frames are
    space-to-depth'd and scaled in one pass, multiplied by every tap's matrix
    at once (``[B*H'*W', s*s*C] x [s*s*C, taps*O]``; O = 32 makes per-tap dots
    thin) and the taps' shifted outputs summed. The hand-written backward
    keeps the ReLU output as its residual, so the pre-activation is not
    recomputed, takes the bias gradient from the masked output gradient as a
    dot with ones, and computes the kernel gradient as one plain dot
    ``x^T dY`` with ``x^T`` rebuilt from the uint8 frames (the residual); the
    uint8 input has no gradient.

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
    # stored x on its leading axis missed XLA:CPU's fast (YNN) dot path, and XLA
    # folds a plain transpose of x back into that dot.
    x_t = _space_to_depth_t(obs, stride, dpre.shape[1] - 1 + th, dpre.shape[2] - 1 + tw)
    (dkernel,) = taps_vjp(jnp.dot(x_t, dy))
    # The bias gradient as a dot with ones: XLA:CPU's reduction over the
    # [B*oh*ow] major axis is much slower than this dot.
    dbias = jnp.dot(jnp.ones((1, dpre.size // o), dpre.dtype), dpre.reshape(-1, o))[0]
    return None, dkernel, dbias


u8_conv_relu.defvjp(_u8_conv_relu_fwd, _u8_conv_relu_bwd)


class DotConv(nn.Module):
    """VALID conv with ``nn.Conv``'s parameters (``kernel [kh, kw, C, O]``,
    ``bias [O]``, same initialisers), computed without convolution HLOs.

    uint8 input goes through :func:`u8_conv_relu` (scaled by 1/255, ReLU
    applied); float input through :func:`conv_valid_dot` plus the bias (no ReLU).
    """

    features: int
    kernel_size: tuple[int, int]
    stride: int = 1

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """x: uint8 or float [B, H, W, C] -> [B, H', W', features]."""
        kernel = self.param(
            "kernel", nn.initializers.lecun_normal(),
            (*self.kernel_size, x.shape[-1], self.features), jnp.float32,
        )
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,), jnp.float32)
        if x.dtype == jnp.uint8:
            return u8_conv_relu(x, kernel, bias, self.stride)
        return conv_valid_dot(x, kernel, self.stride) + bias
