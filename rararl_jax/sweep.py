"""Seeds (and sweepable hyperparameters) vmapped over, and sharded across devices.

The whole :class:`~rararl_jax.train.TrainState` gets a leading seed axis;
``jax.jit(jax.vmap(train_chunk))`` then trains every seed in one program. When
the number of seeds is a multiple of the number of devices, the seed axis is
sharded over a 1-D ``jax.sharding.Mesh`` named ``"seed"``, so each device
trains its share (computation follows the data's sharding). On one device
nothing is sharded.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from rararl_jax._xla import jit


def seed_keys(seed: int, num_seeds: int, first: int = 0) -> jax.Array:
    """One typed key per seed: seed ``i`` of a sweep is ``fold_in(key(seed), i)``.

    Folding in the index (rather than splitting) keeps seed ``i`` the same
    whatever the sweep size, and never lets two seeds share an initialisation.
    ``first``: the index of the first seed, so that a sweep continued with more
    seeds (seeds ``first .. first + num_seeds - 1``) draws exactly the keys those
    seeds have in one sweep of ``first + num_seeds``.
    """
    base = jax.random.key(seed)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(np.arange(first, first + num_seeds, dtype=np.uint32))


def use_cpu_devices(count: int) -> None:
    """Split the host CPU into ``count`` JAX devices (``jax_num_cpu_devices``), so that seeds can be
    sharded over them (:func:`seed_sharding`): on a 2-core machine two devices train 6 seeds ~1.9x
    faster than one (docs/performance.md), since XLA:CPU runs one device's small ops on about one core.

    Must be called before JAX starts its backend (before the first ``jax.devices()`` or computation);
    the trainer's CLIs do it first thing (``--cpu-devices``).

    Raises:
      ValueError: ``count`` < 1, or the backend is already running with another device count.
    """
    if count < 1:
        raise ValueError(f"--cpu-devices must be >= 1; got {count}")
    try:
        jax.config.update("jax_num_cpu_devices", int(count))
    except RuntimeError as err:  # the backend already started
        if len(jax.devices("cpu")) != count:
            raise ValueError(f"cannot use {count} CPU devices: JAX's backend already started with "
                             f"{len(jax.devices('cpu'))} ({err})") from None


def seed_sharding(num_seeds: int, devices: list | None = None) -> NamedSharding | None:
    """A sharding that splits the leading (seed) axis over ``devices``, or None.

    Returns None on a single device, or when ``num_seeds`` is not a multiple of
    the device count (then everything runs on the default device).
    """
    devices = list(jax.devices() if devices is None else devices)
    if len(devices) < 2 or num_seeds % len(devices):
        return None
    mesh = Mesh(np.array(devices), ("seed",))
    return NamedSharding(mesh, PartitionSpec("seed"))


def shard(tree: Any, sharding: NamedSharding | None) -> Any:
    """Place every leaf of ``tree`` (leading seed axis) with ``sharding``; no-op for None."""
    if sharding is None:
        return tree
    return jax.device_put(tree, sharding)


def vmap_seeds(init: Callable, train_chunk: Callable, *, donate: bool = True):
    """Jitted, seed-vmapped versions of a trainer's ``init`` and ``train_chunk``.

    Returns:
      ``(init_v, chunk_v)``: ``init_v(keys[S], hparams[S] | None)`` and
      ``chunk_v(state[S]) -> (state[S], metrics[S, T])``.
    """

    def init_many(keys, hparams=None):
        if hparams is None:
            return jax.vmap(init)(keys)
        return jax.vmap(init)(keys, hparams)

    init_v = jit(init_many)
    chunk_v = jit(jax.vmap(train_chunk), donate_argnums=(0,) if donate else ())
    return init_v, chunk_v


def stack_hparams(hparams_list: list[Any]) -> Any:
    """Stack per-run hyperparameter pytrees along a new leading axis (for a vmapped sweep)."""
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *hparams_list)
