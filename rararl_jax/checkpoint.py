"""orbax checkpoints: the full resumable training state, and policy-only snapshots.

* :class:`Checkpointer` keeps the latest ``keep`` full states (params,
  optimizer, replay, env, rng, counters) under ``RUN/checkpoints/STEP``, with
  a small JSON of host-side metadata beside each. orbax writes each
  checkpoint into a temporary folder and renames it when complete, so a run
  killed at any moment leaves its last complete checkpoint intact.
* :func:`save_snapshot` / :func:`load_snapshot` write and read the acting
  networks' parameters only (``RUN/snapshots/STEP``), at a fixed interval,
  for evaluation curves.

Checksums: every checkpoint also holds the CRC-32 of each array's bytes
(with its dtype and shape), written in the same atomic orbax commit as the
arrays; :meth:`Checkpointer.restore` recomputes them on what it read back.
So a data file changed after it was written (a disk fault, a file overwritten
in place) is caught even where orbax itself reads it without complaint. A
corrupt latest checkpoint is moved aside to ``STEP.corrupt`` and the
previous complete one restored, with a warning; with none left, restore
raises :class:`CheckpointError` naming the problem. Snapshots carry the same
checksums in a ``checksums.json`` beside their arrays. Checkpoints written
before checksums existed restore unverified.

Typed PRNG keys are stored as their raw ``key_data`` and re-wrapped on restore.

orbax's advice about the checkpoint cadence (absl's ``Waiting for previous save
to complete took ... consider checkpointing less frequently``) is filtered out
of absl's logger (:class:`CadenceFilter`): :meth:`Checkpointer.save` blocks until
its save is written, and orbax counts that wait as the next save waiting for
this one, so the message describes the project's own choice, not a problem.
Every other orbax message, errors included, still reaches the terminal.
"""

from __future__ import annotations

import json
import logging
import sys
import zlib
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp


class CheckpointError(RuntimeError):
    """A missing, incomplete or corrupt checkpoint, described in one line."""


_CHECKSUM_ALGORITHM = "crc32"
_SNAPSHOT_CHECKSUMS = "checksums.json"


def checksums(tree: Any) -> dict[str, int | None]:
    """CRC-32 of every leaf's dtype, shape and bytes, keyed by the leaf's tree path.

    Leaves that this process cannot read whole (arrays sharded over several
    hosts) get ``None`` and are not verified.
    """
    out: dict[str, int | None] = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        name = jax.tree_util.keystr(path)
        if not getattr(leaf, "is_fully_addressable", True):
            out[name] = None
            continue
        arr = np.ascontiguousarray(np.asarray(leaf))
        crc = zlib.crc32(f"{arr.dtype.str}{arr.shape}".encode())
        out[name] = zlib.crc32(arr.reshape(-1).view(np.uint8), crc)
    return out


def _mismatch(expected: dict[str, Any], tree: Any) -> str | None:
    """Why ``tree`` does not match the checksums ``expected`` (None if it does)."""
    if expected.get("algorithm") != _CHECKSUM_ALGORITHM:
        return f"unknown checksum algorithm {expected.get('algorithm')!r}"
    want, got = expected["leaves"], checksums(tree)
    if set(want) != set(got):
        return f"its arrays are not those its checksums list ({len(want)} listed, {len(got)} read)"
    bad = [k for k, v in want.items() if v is not None and got[k] is not None and v != got[k]]
    if bad:
        more = f" and {len(bad) - 1} more" if len(bad) > 1 else ""
        return f"checksum mismatch in {bad[0]}{more}: the data changed after it was written"
    return None


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return (text.splitlines()[0] if text else type(err).__name__)[:160]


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


class _Unusable(CheckpointError):
    """One checkpoint that cannot be restored: ``step`` and the ``reason``."""

    def __init__(self, directory: Path, step: int, reason: str):
        super().__init__(f"checkpoint {step} in {directory} is {reason}")
        self.step, self.reason = step, reason


class CadenceFilter(logging.Filter):
    """Drops orbax's checkpoint-cadence advice (``Waiting for previous save to complete took ...``); keeps the rest."""

    PREFIX = "Waiting for previous save to complete took"

    def filter(self, record: logging.LogRecord) -> bool:
        return not (isinstance(record.msg, str) and record.msg.startswith(self.PREFIX))


def quiet_cadence_warnings() -> None:
    """Install :class:`CadenceFilter` on absl's logger (where orbax logs), once per process."""
    absl_logger = logging.getLogger("absl")
    if not any(isinstance(f, CadenceFilter) for f in absl_logger.filters):
        absl_logger.addFilter(CadenceFilter())


def _warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr)


class Checkpointer:
    """Save and restore full training states in ``directory`` (latest ``keep`` kept)."""

    def __init__(self, directory: str | Path, keep: int = 2):
        self.directory = Path(directory).resolve()
        quiet_cadence_warnings()
        options = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True)
        self._manager = ocp.CheckpointManager(self.directory, options=options)

    def latest_step(self) -> int | None:
        """Step of the newest complete checkpoint, or None."""
        self._manager.reload()
        return self._manager.latest_step()

    def all_steps(self) -> list[int]:
        """Steps of every complete checkpoint, oldest first."""
        self._manager.reload()
        return sorted(self._manager.all_steps())

    def save(self, step: int, state: Any, meta: dict[str, Any]) -> None:
        """Write ``state`` (any pytree), JSON ``meta`` and the state's :func:`checksums` as
        checkpoint ``step``, in one atomic commit; blocks until done."""
        storable = to_storable(state)
        sums = {"algorithm": _CHECKSUM_ALGORITHM, "leaves": checksums(storable)}
        self._manager.save(
            int(step),
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(storable),
                meta=ocp.args.JsonSave(meta),
                checksums=ocp.args.JsonSave(sums),
            ),
            force=True,
        )
        self._manager.wait_until_finished()

    def _restore_step(self, template: Any, step: int) -> tuple[Any, dict[str, Any]]:
        """Read checkpoint ``step`` and verify its checksums (if it has them).

        Raises:
          _Unusable: naming the step and what is wrong with it.
        """
        has_sums = (self.directory / str(step) / "checksums").is_dir()
        items = {"state": ocp.args.StandardRestore(_abstract(template)), "meta": ocp.args.JsonRestore()}
        if has_sums:
            items["checksums"] = ocp.args.JsonRestore()
        try:
            restored = self._manager.restore(step, args=ocp.args.Composite(**items))
        except Exception as err:  # orbax raises many kinds; all mean "unreadable"
            raise _Unusable(self.directory, step, f"corrupt or incomplete ({_first_line(err)})") from None
        if has_sums:
            try:
                problem = _mismatch(dict(restored["checksums"]), restored["state"])
            except Exception as err:  # a damaged checksums item
                problem = f"its checksums cannot be read ({_first_line(err)})"
            if problem:
                raise _Unusable(self.directory, step, f"corrupt ({problem})")
        return from_storable(restored["state"], template), dict(restored["meta"])

    def _move_aside(self, step: int) -> Path | None:
        """Rename checkpoint ``step`` to ``STEP.corrupt`` (orbax ignores it); None if that fails."""
        src = self.directory / str(step)
        dst = self.directory / f"{step}.corrupt"
        n = 1
        while dst.exists():
            dst, n = self.directory / f"{step}.corrupt-{n}", n + 1
        try:
            src.rename(dst)
        except OSError:
            return None
        self._manager.reload()
        return dst

    def restore(self, template: Any, step: int | None = None,
                warn: Callable[[str], None] | None = None) -> tuple[Any, dict[str, Any]]:
        """Restore checkpoint ``step`` into the structure of ``template``, checksums verified.

        With ``step=None``: the newest checkpoint that reads back intact. Newer
        ones that are corrupt are renamed to ``STEP.corrupt`` (so the run can
        save those steps again) and reported through ``warn`` (default: a
        ``warning:`` line on stderr), one line each.

        Raises:
          CheckpointError: no checkpoint; the given ``step`` is corrupt or
            incomplete; or, with ``step=None``, every checkpoint is.
        """
        if step is not None:
            return self._restore_step(template, int(step))
        steps = self.all_steps()
        if not steps:
            raise CheckpointError(f"no checkpoint in {self.directory}")
        failed: list[_Unusable] = []
        for s in reversed(steps):
            try:
                restored = self._restore_step(template, s)
            except _Unusable as err:
                failed.append(err)
                continue
            for err in failed:
                moved = self._move_aside(err.step)
                where = f"moved it to {moved.name}" if moved else "could not move it aside"
                (warn or _warn)(f"{err}; {where} and restored checkpoint {s} instead")
            return restored
        if len(failed) == 1:
            raise CheckpointError(f"{failed[0]}; no earlier checkpoint to fall back to")
        reasons = "; ".join(f"{err.step}: {err.reason}" for err in failed)
        raise CheckpointError(f"every checkpoint in {self.directory} is unusable ({reasons})")

    def close(self) -> None:
        self._manager.close()


def save_snapshot(directory: str | Path, step: int, params: dict[str, Any]) -> Path:
    """Write policy-only parameters (e.g. ``{"protagonist": p, "adversary": a}``) as ``directory/STEP``,
    with their :func:`checksums` in ``directory/STEP/checksums.json``."""
    path = Path(directory).resolve() / f"{int(step):010d}"
    if path.exists():
        return path
    params = jax.tree.map(np.asarray, params)
    ckptr = ocp.StandardCheckpointer()
    ckptr.save(path, params)
    ckptr.wait_until_finished()
    ckptr.close()
    tmp = path / f".{_SNAPSHOT_CHECKSUMS}.tmp"
    tmp.write_text(json.dumps({"algorithm": _CHECKSUM_ALGORITHM, "leaves": checksums(params)}))
    tmp.replace(path / _SNAPSHOT_CHECKSUMS)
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
    """Read a snapshot written by :func:`save_snapshot` (NumPy/JAX arrays), checksums verified.

    Raises:
      CheckpointError: the snapshot cannot be read or fails its checksums.
    """
    path = Path(path).resolve()
    ckptr = ocp.StandardCheckpointer()
    try:
        params = ckptr.restore(path)
    except Exception as err:
        raise CheckpointError(f"snapshot {path} cannot be read ({type(err).__name__})") from None
    finally:
        ckptr.close()
    sums = path / _SNAPSHOT_CHECKSUMS
    if sums.is_file():
        try:
            problem = _mismatch(json.loads(sums.read_text()), params)
        except Exception as err:
            problem = f"its checksums cannot be read ({_first_line(err)})"
        if problem:
            raise CheckpointError(f"snapshot {path} is corrupt ({problem})")
    return params
