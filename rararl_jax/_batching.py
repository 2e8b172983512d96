"""Helpers for ``jax.custom_batching.custom_vmap`` rules."""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp


def broadcast_unbatched(axis_size: int, in_batched: Sequence[bool], args: Sequence[jax.Array]) -> list[jax.Array]:
    """``args`` with each unbatched one given the leading batch axis of size ``axis_size``
    (what a ``def_vmap`` rule receives: ``in_batched`` flags, batched args lead with that axis)."""
    return [x if b else jnp.broadcast_to(x, (axis_size, *x.shape)) for x, b in zip(args, in_batched)]
