"""Helpers for ``jax.custom_batching.custom_vmap`` rules, and a ``lax.cond`` that stays a branch under ``vmap``."""

from __future__ import annotations

from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp


def broadcast_unbatched(axis_size: int, in_batched: Sequence[bool], args: Sequence[jax.Array]) -> list[jax.Array]:
    """``args`` with each unbatched one given the leading batch axis of size ``axis_size``
    (what a ``def_vmap`` rule receives: ``in_batched`` flags, batched args lead with that axis)."""
    return [x if b else jnp.broadcast_to(x, (axis_size, *x.shape)) for x, b in zip(args, in_batched)]


def cond_any(pred: jax.Array, true_fn: Callable, false_fn: Callable, *operands: Any) -> Any:
    """``jax.lax.cond(pred, true_fn, false_fn, *operands)`` that stays a branch under ``vmap``.

    Under ``vmap`` a ``lax.cond`` with a batched predicate becomes a select
    that computes both branches for every element. Here the batched version
    computes ``true_fn`` (for every element, selecting per element) only when
    ``pred`` holds for some element, and otherwise only ``false_fn``; nested
    ``vmap`` applies the rule level by level. ``false_fn`` runs in both cases,
    so keep it cheap (e.g. return the operands). The seed-vmapped trainer uses
    it for updates that are not due, e.g. an adversary with no transitions yet:
    on the shared step clock they are due for all seeds or for none.

    ``true_fn`` and ``false_fn`` must not close over traced values, including
    constants made inside a trace (``jnp.float32(x)`` there is traced): pass
    those as ``operands`` (a pytree of arrays) or make them inside the branch.
    They must return the same structure.
    """
    leaves, tree = jax.tree.flatten(operands)
    t_fn = lambda *a: true_fn(*tree.unflatten(a))  # noqa: E731
    f_fn = lambda *a: false_fn(*tree.unflatten(a))  # noqa: E731

    @jax.custom_batching.custom_vmap
    def branch(p, *xs):
        return jax.lax.cond(p, t_fn, f_fn, *xs)

    @branch.def_vmap
    def _branch_batched(axis_size, in_batched, p, *xs):
        p = p if in_batched[0] else jnp.broadcast_to(p, (axis_size,))
        xs = broadcast_unbatched(axis_size, in_batched[1:], xs)

        def either(pp, *a):
            t, f = jax.vmap(t_fn)(*a), jax.vmap(f_fn)(*a)
            return jax.tree.map(lambda x, y: jnp.where(pp.reshape(pp.shape + (1,) * (x.ndim - 1)), x, y), t, f)

        out = cond_any(jnp.any(p), either, lambda pp, *a: jax.vmap(f_fn)(*a), p, *xs)
        return out, jax.tree.map(lambda _: True, out)

    return branch(pred, *leaves)
