"""orbax checkpoints: the full resumable training state, and policy-only snapshots.

* :class:`Checkpointer` keeps the latest ``keep`` full states (params,
  optimizer, replay, env, rng, counters) under ``RUN/checkpoints/STEP``, with
  a small JSON of host-side metadata beside each. orbax writes each
  checkpoint into a temporary folder and renames it when complete, so a run
  killed at any moment leaves its last complete checkpoint intact.
* :func:`save_snapshot` / :func:`load_snapshot` write and read the acting
  networks' parameters only (``RUN/snapshots/STEP``), at a fixed interval,
  for evaluation curves.

Typed PRNG keys are stored as their raw ``key_data`` and re-wrapped on restore.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp


class CheckpointError(RuntimeError):
    """A missing, incomplete or corrupt checkpoint, described in one line."""


def _is_key(x: Any) -> bool:
    return hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def to_storable(tree: Any) -> Any:
    """Replace typed PRNG keys by their uint32 key data."""
    return jax.tree.map(lambda x: jax.random.key_data(x) if _is_key(x) else x, tree)


def from_storable(stored: Any, template: Any) -> Any:
    """Inverse of :func:`to_storable`, guided by a template with the original leaves."""
    def back(s, t):
        if _is_key(t):
            return jax.random.wrap_key_data(jnp.asarray(s), impl=jax.random.key_impl(t))
        return s

    return jax.tree.map(back, stored, template)


def _abstract(tree: Any) -> Any:
    def spec(x):
        sharding = getattr(x, "sharding", None)
        return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding)

    return jax.tree.map(spec, to_storable(tree))


class Checkpointer:
    """Save and restore full training states in ``directory`` (latest ``keep`` kept)."""

    def __init__(self, directory: str | Path, keep: int = 2):
        self.directory = Path(directory).resolve()
        options = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True)
        self._manager = ocp.CheckpointManager(self.directory, options=options)

    def latest_step(self) -> int | None:
        """Step of the newest complete checkpoint, or None."""
        self._manager.reload()
        return self._manager.latest_step()

    def save(self, step: int, state: Any, meta: dict[str, Any]) -> None:
        """Write ``state`` (any pytree) and JSON ``meta`` as checkpoint ``step``; blocks until done."""
        self._manager.save(
            int(step),
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(to_storable(state)),
                meta=ocp.args.JsonSave(meta),
            ),
            force=True,
        )
        self._manager.wait_until_finished()

    def restore(self, template: Any, step: int | None = None) -> tuple[Any, dict[str, Any]]:
        """Restore checkpoint ``step`` (default latest) into the structure of ``template``.

        Raises:
          CheckpointError: no checkpoint, or one that cannot be read.
        """
        step = self.latest_step() if step is None else step
        if step is None:
            raise CheckpointError(f"no checkpoint in {self.directory}")
        try:
            restored = self._manager.restore(
                step,
                args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(_abstract(template)),
                    meta=ocp.args.JsonRestore(),
                ),
            )
        except Exception as err:  # orbax raises many kinds; all mean "unreadable"
            msg = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise CheckpointError(
                f"checkpoint {step} in {self.directory} is corrupt or incomplete ({msg[:160]})"
            ) from None
        return from_storable(restored["state"], template), dict(restored["meta"])

    def close(self) -> None:
        self._manager.close()


def save_snapshot(directory: str | Path, step: int, params: dict[str, Any]) -> Path:
    """Write policy-only parameters (e.g. ``{"protagonist": p, "adversary": a}``) as ``directory/STEP``."""
    path = Path(directory).resolve() / f"{int(step):010d}"
    if path.exists():
        return path
    ckptr = ocp.StandardCheckpointer()
    ckptr.save(path, jax.tree.map(np.asarray, params))
    ckptr.wait_until_finished()
    ckptr.close()
    return path


def list_snapshots(directory: str | Path) -> list[tuple[int, Path]]:
    """(step, path) of every complete snapshot in ``directory``, by step."""
    root = Path(directory)
    if not root.is_dir():
        return []
    out = []
    for p in root.iterdir():
        if p.is_dir() and p.name.isdigit():
            out.append((int(p.name), p))
    return sorted(out)


def load_snapshot(path: str | Path) -> dict[str, Any]:
    """Read a snapshot written by :func:`save_snapshot` (NumPy/JAX arrays)."""
    ckptr = ocp.StandardCheckpointer()
    try:
        return ckptr.restore(Path(path).resolve())
    except Exception as err:
        raise CheckpointError(f"snapshot {path} cannot be read ({type(err).__name__})") from None
    finally:
        ckptr.close()
