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

from typing import Sequence

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp

from rararl_jax.agent.conv_cpu import DotConv

TORSOS = ("nature", "mlp")
CONV_IMPLS = ("lax", "dot")


def default_conv_impl() -> str:
    """``"dot"`` on CPU, ``"lax"`` elsewhere (see :class:`NatureTorso`)."""
    return "dot" if jax.default_backend() == "cpu" else "lax"


class NatureTorso(nn.Module):
    """Nature-DQN convolutions (Mnih et al. 2015): uint8 NHWC -> [B, 3136].

    Attributes:
      conv_impl: ``"lax"`` (``nn.Conv``, convolution HLOs), ``"dot"``
        (:mod:`rararl_jax.agent.conv_cpu`: space-to-depth, shifted slices and
        dots, no convolution HLO; the first layer on uint8 frames as one
        output-taps dot) or ``None`` = :func:`default_conv_impl`. Both give the
        same parameters (names ``Conv_0..2``, shapes of ``nn.Conv``) and the
        same outputs/gradients up to float rounding, so params are
        interchangeable.

        ``"dot"`` is the CPU default because XLA:CPU runs convolution HLOs
        inside a while loop (the trainer's scan) many times slower than at
        the top level of a jitted call; a standalone jitted update is faster
        with ``"lax"``. On GPU (cuDNN) the default is ``"lax"``. Measurements:
        docs/perf_conv_loop.md.
    """

    conv_impl: str | None = None

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """Args: x uint8/float [B, 84, 84, C] (uint8 is scaled by 1/255)."""
        impl = self.conv_impl or default_conv_impl()
        if impl not in CONV_IMPLS:
            raise ValueError(f"conv_impl must be one of {CONV_IMPLS}, got {impl!r}")
        # impl "dot" takes uint8 frames straight into its first layer (conv_cpu.u8_conv_relu:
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
                conv = DotConv(f, (k, k), s, name=f"Conv_{i}")
            x = conv(x) if (fused_first and i == 0) else nn.relu(conv(x))
        return x.reshape((x.shape[0], -1))  # [B, 7*7*64 = 3136]


class MLPTorso(nn.Module):
    """ReLU MLP for float32 state vectors [B, D], optionally with LayerNorm before each ReLU."""

    features: Sequence[int] = (256, 256)
    layer_norm: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """Args: x float [B, D]. Returns [B, features[-1]]."""
        x = x.astype(jnp.float32)
        for f in self.features:
            x = nn.Dense(f)(x)
            x = nn.relu(nn.LayerNorm()(x) if self.layer_norm else x)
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
      layer_norm: LayerNorm before the ReLU of every MLP-torso layer and of the
        shared Dense (``torso="mlp"`` only; a stabiliser of the state learner,
        docs/learning_paper_state.md).
      conv_impl: conv formulation of the Nature torso, see
        :class:`NatureTorso` (``None``: ``"dot"`` on CPU, ``"lax"`` else).
      dueling: each head as a value and an advantage stream on the same input,
        ``Q^i(s, a) = V^i(s) + A^i(s, a) - mean_a' A^i(s, a')`` (Wang et al. 2016);
        the loss and targets are unchanged.
      head_hidden: width of a Dense + ReLU layer of each head's own before its
        output (Osband et al. 2016's heads); 0: the heads are linear.
    """

    num_heads: int
    num_actions: int = 9
    torso: str = "nature"
    mlp_features: Sequence[int] = (256, 256)
    hidden: int = 512
    conv_impl: str | None = None
    layer_norm: bool = False
    dueling: bool = False
    head_hidden: int = 0

    @nn.compact
    def __call__(self, obs: jax.Array, heads: jax.Array | None = None) -> jax.Array:
        """Q-values of every head, or of the heads ``heads`` only.

        Args:
          obs: uint8 [B, H, W, C] pixels (``torso="nature"``) or float32
            [B, D] states (``torso="mlp"``).
          heads: optional int [m] head indices: only these heads are computed
            (an update trains ``heads_per_update`` of the k heads, and needs no others).

        Returns:
          float32 [B, k, A]: ``q[b, i, a] = Q^i(s_b, a)``; with ``heads``,
          [B, m, A] with ``q[b, j, a] = Q^{heads[j]}(s_b, a)``.
        """
        if self.torso == "nature":
            chex.assert_rank(obs, 4)
            h = NatureTorso(self.conv_impl, name="torso")(obs)
        elif self.torso == "mlp":
            chex.assert_rank(obs, 2)
            h = MLPTorso(tuple(self.mlp_features), self.layer_norm, name="torso")(obs)
        else:
            raise ValueError(f"torso must be one of {TORSOS}, got {self.torso!r}")
        h = nn.Dense(self.hidden, name="shared")(h)
        if self.layer_norm and self.torso == "mlp":
            h = nn.LayerNorm(name="shared_norm")(h)
        h = nn.relu(h)
        if self.head_hidden:
            ln = self.layer_norm and self.torso == "mlp"
            h = _HeadHidden(self.num_heads, self.head_hidden, ln, name="head_hidden")(h, heads)
            heads_in = None  # h is already [B, m, H]: one input per computed head
        else:
            heads_in = heads
        q = _Heads(self.num_heads, self.num_actions, name="heads")(h, heads_in, heads)
        if not self.dueling:
            return q
        v = _Heads(self.num_heads, 1, name="value")(h, heads_in, heads)  # [B, m, 1]
        return v + q - jnp.mean(q, axis=-1, keepdims=True)


class _Heads(nn.Module):
    """The k heads as one ``Dense(k * A)`` (the parameters of ``nn.Dense``: ``kernel``
    [hidden, k * A], ``bias`` [k * A], same initialisers), optionally only some of them."""

    num_heads: int
    num_actions: int

    @nn.compact
    def __call__(self, h: jax.Array, heads_in: jax.Array | None, heads: jax.Array | None) -> jax.Array:
        """``h``: [B, hidden] shared by every head, or [B, m, hidden] with one input per
        computed head (``heads_in=None`` then, and ``heads`` names those m heads)."""
        k, a = self.num_heads, self.num_actions
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (h.shape[-1], k * a))
        bias = self.param("bias", nn.initializers.zeros_init(), (k * a,))
        if h.ndim == 3:
            kernel, bias = kernel.reshape(-1, k, a), bias.reshape(k, a)
            if heads is not None:
                kernel, bias = jnp.take(kernel, heads, axis=1), jnp.take(bias, heads, axis=0)
            return jnp.einsum("bmh,hma->bma", h, kernel) + bias  # [B, m, A]
        if heads_in is None:
            return (h @ kernel + bias).reshape((h.shape[0], k, a))  # [B, k, A]
        kernel = jnp.take(kernel.reshape(-1, k, a), heads_in, axis=1)  # [hidden, m, A]
        bias = jnp.take(bias.reshape(k, a), heads_in, axis=0)  # [m, A]
        return jnp.einsum("bh,hma->bma", h, kernel) + bias  # [B, m, A]


class _HeadHidden(nn.Module):
    """Each head's own Dense(width) (+ LayerNorm) + ReLU on the shared features, as one
    ``[hidden, k * width]`` kernel: [B, hidden] -> [B, m, width] for the heads ``heads``
    (all k when None)."""

    num_heads: int
    width: int
    layer_norm: bool

    @nn.compact
    def __call__(self, h: jax.Array, heads: jax.Array | None) -> jax.Array:
        k, w = self.num_heads, self.width
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (h.shape[-1], k * w))
        bias = self.param("bias", nn.initializers.zeros_init(), (k * w,))
        kernel, bias = kernel.reshape(-1, k, w), bias.reshape(k, w)
        if heads is not None:
            kernel, bias = jnp.take(kernel, heads, axis=1), jnp.take(bias, heads, axis=0)
        z = jnp.einsum("bh,hmw->bmw", h, kernel) + bias  # [B, m, width]
        if self.layer_norm:
            z = nn.LayerNorm(name="norm")(z)  # over each head's own width
        return nn.relu(z)
