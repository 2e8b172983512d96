"""The run directory: its layout, and every read and write of it.

A training run writes one folder::

    RUN/config.yaml        the resolved config
    RUN/run.json           seeds, devices and other run-level facts
    RUN/hparams.json       each seed's sweepable values (lambda, bootstrap rate) per learning agent
    RUN/metrics.jsonl      one row per chunk and seed
    RUN/tensorboard/seed_S TensorBoard event files of the same rows, per seed (:mod:`rararl_jax.tblog`)
    RUN/checkpoints/STEP   full resumable states (orbax; the latest ``train.keep_checkpoints``)
    RUN/snapshots/STEP     policy-only parameters of the learning agents, every ``train.snapshot_every``
    RUN/training.png       the learning curve, written at the end

:class:`RunDir` is the one place that knows this: the trainer, the
evaluator, ``reproduce`` and the notebooks ask it whether a folder holds
checkpoints, whether a run is complete and what its seeds' hparams were.
orbax writes a checkpoint or snapshot into a temporary folder and renames it
to its step when complete, so only digit-named entries count.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path
from typing import Any

import jax
import numpy as np

from rararl_jax import checkpoint as ckpt
from rararl_jax.config import Config, load_saved_config, save_config


class RunError(RuntimeError):
    """A problem with the run directory or its contents, in one line."""


def final_step(config: Config) -> int:
    """The env step a complete run of ``config`` ends at (whole chunks, so at least total_steps)."""
    return config.num_chunks * config.chunk_iters * config.env.num_envs


def _steps(folder: Path) -> list[int]:
    """Steps of the complete (digit-named) entries of ``folder``, sorted."""
    if not folder.is_dir():
        return []
    return sorted(int(p.name) for p in folder.iterdir() if p.is_dir() and p.name.isdigit())


def _jsonable(value: Any) -> Any:
    """NaN/inf become null so that metrics.jsonl is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _flat(tree: Any) -> dict[str, Any]:
    """``{"protagonist.risk_lambda": leaf, ...}`` of a pytree of dicts and dataclasses."""
    def name(path):
        return ".".join(str(getattr(k, "key", getattr(k, "name", k))) for k in path)

    return {name(path): leaf for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]}


class RunDir:
    """A training run's folder (see the module docstring for its layout)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.config_file = self.path / "config.yaml"
        self.info_file = self.path / "run.json"
        self.hparams_file = self.path / "hparams.json"
        self.metrics_file = self.path / "metrics.jsonl"
        self.tensorboard = self.path / "tensorboard"
        self.checkpoints = self.path / "checkpoints"
        self.snapshots = self.path / "snapshots"
        self.training_png = self.path / "training.png"

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    # --- what the folder holds -------------------------------------------------
    def is_run(self) -> bool:
        """Whether the folder is a run directory (has a config.yaml)."""
        return self.config_file.exists()

    def config(self) -> Config:
        """The run's saved config; FileNotFoundError if the folder is not a run directory."""
        if not self.is_run():
            raise FileNotFoundError(f"{self.path} is not a run directory (no config.yaml)")
        return load_saved_config(self.config_file)

    def info(self) -> dict[str, Any]:
        """run.json (empty if missing)."""
        return json.loads(self.info_file.read_text()) if self.info_file.exists() else {}

    def seeds(self, config: Config | None = None) -> list[int]:
        """The run's seeds (run.json; else the config's one seed)."""
        config = self.config() if config is None else config
        return list(self.info().get("seeds", [config.seed]))

    def checkpoint_steps(self) -> list[int]:
        """Steps of the complete checkpoints (a temporary folder left by a kill does not count)."""
        return _steps(self.checkpoints)

    def has_checkpoints(self) -> bool:
        """Whether there is a complete checkpoint to resume from."""
        return bool(self.checkpoint_steps())

    def snapshot_list(self) -> list[tuple[int, Path]]:
        """(step, path) of every complete policy snapshot, by step."""
        return ckpt.list_snapshots(self.snapshots)

    def is_complete(self) -> bool:
        """Whether training finished: a complete checkpoint and a complete snapshot at the final step."""
        if not self.is_run():
            return False
        last = final_step(self.config())
        return last in self.checkpoint_steps() and last in {s for s, _ in self.snapshot_list()}

    # --- writing ---------------------------------------------------------------
    def check_writable(self) -> None:
        """Create the folder; RunError if it cannot be written."""
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=self.path, prefix=".write-test-"):
                pass
        except OSError as err:
            raise RunError(f"output directory {self.path} is not writable ({err.strerror or err})") from None

    def create(self, config: Config, info: dict[str, Any], hparams: Any) -> None:
        """Write a new run's config.yaml, run.json and hparams.json (seed-stacked hparams pytree)."""
        save_config(config, self.config_file)
        self.info_file.write_text(json.dumps(info, indent=2))
        # float32 values as their shortest round-tripping decimal (0.1, not 0.10000000149011612)
        flat = {k: [float(str(x)) for x in np.asarray(v, np.float32).reshape(-1)]
                for k, v in _flat(jax.device_get(hparams)).items()}
        self.hparams_file.write_text(json.dumps(flat, indent=2))

    def update_config(self, config: Config) -> None:
        """Rewrite config.yaml (a resumed run extended to more steps)."""
        save_config(config, self.config_file)

    def hparams(self, template: Any, num_seeds: int) -> Any:
        """The seeds' saved hparams in the structure of ``template`` (one run's values), leaves [S] float32.

        A run directory without hparams.json (written before it existed) gets
        ``template`` repeated for every seed.
        """
        saved = json.loads(self.hparams_file.read_text()) if self.hparams_file.exists() else {}
        names = list(_flat(template))
        leaves, treedef = jax.tree_util.tree_flatten(template)
        out = []
        for name, leaf in zip(names, leaves):
            values = saved.get(name)
            out.append(np.asarray(values, np.float32) if values is not None
                       else np.full((num_seeds,), np.asarray(leaf), np.float32))
        return jax.tree_util.tree_unflatten(treedef, out)

    def checkpointer(self, keep: int) -> ckpt.Checkpointer:
        """The orbax checkpointer of ``checkpoints/``."""
        return ckpt.Checkpointer(self.checkpoints, keep=keep)

    def save_snapshot(self, step: int, params: dict[str, Any]) -> Path:
        """Write the learning agents' parameters ``{name: params}`` as snapshot ``step``."""
        return ckpt.save_snapshot(self.snapshots, step, params)

    def load_snapshot(self, step: int | None = None, average: int = 1) -> dict[str, Any]:
        """Snapshot ``step`` (default: the last); FileNotFoundError if there is none.

        ``average`` > 1: the leaf-wise mean of the ``average`` consecutive snapshots ending at
        ``step`` (fewer where the run has fewer before it): stochastic weight averaging, as
        ``eval.average_snapshots`` asks (:meth:`averaged_steps` names them).
        """
        snaps = dict(self.snapshot_list())
        loaded = [ckpt.load_snapshot(snaps[s]) for s in self._averaged(snaps, step, average)]
        if len(loaded) == 1:
            return loaded[0]
        return jax.tree.map(lambda *xs: (sum(np.asarray(x, np.float64) for x in xs) / len(xs)).astype(
            np.asarray(xs[0]).dtype), *loaded)

    def load_evaluated(self, step: int | None = None, config: Config | None = None) -> dict[str, Any]:
        """The parameters evaluation reads at snapshot ``step``: :meth:`load_snapshot` averaged over
        ``config.eval.average_snapshots`` (``config``: the run's own when None)."""
        config = self.config() if config is None else config
        return self.load_snapshot(step, average=config.eval.average_snapshots)

    def averaged_steps(self, step: int | None = None, average: int = 1) -> list[int]:
        """The snapshot steps :meth:`load_snapshot` averages for ``step`` (default: the last), oldest first.

        Raises:
          FileNotFoundError: the run has no snapshots.
          ValueError: ``average`` < 1.
          KeyError: the run has no snapshot at ``step``.
        """
        return self._averaged(dict(self.snapshot_list()), step, average)

    def _averaged(self, snaps: dict[int, Path], step: int | None, average: int) -> list[int]:
        if not snaps:
            raise FileNotFoundError(f"{self.path} has no policy snapshots (snapshots/)")
        if average < 1:
            raise ValueError(f"average must be >= 1; got {average}")
        steps = sorted(snaps)
        step = steps[-1] if step is None else step
        if step not in snaps:
            raise KeyError(f"{self.path} has no snapshot at step {step} (it has {steps})")
        i = steps.index(step)
        return steps[max(0, i + 1 - average):i + 1]

    # --- metrics.jsonl ---------------------------------------------------------
    def append_metrics(self, rows: list[dict[str, Any]]) -> None:
        """Append rows to metrics.jsonl (NaN as null)."""
        with self.metrics_file.open("a") as f:
            for r in rows:
                f.write(json.dumps({k: _jsonable(v) for k, v in r.items()}) + "\n")

    def read_metrics(self) -> list[dict[str, Any]]:
        """All rows of metrics.jsonl."""
        if not self.metrics_file.exists():
            return []
        return [json.loads(line) for line in self.metrics_file.read_text().splitlines() if line.strip()]

    def truncate_metrics(self, last_chunk: int) -> None:
        """Drop rows written after chunk ``last_chunk`` (the checkpoint a run resumes from)."""
        if not self.metrics_file.exists():
            return
        keep = [line for line in self.metrics_file.read_text().splitlines()
                if line.strip() and json.loads(line)["chunk"] <= last_chunk]
        self.metrics_file.write_text("".join(line + "\n" for line in keep))


def check_writable_file(path: str | Path) -> Path:
    """RunError unless ``path`` can be written as a file (not a folder; its folder exists and is writable).

    Nothing is created or changed: an output is checked before the work that produces it.
    """
    path = Path(path)
    if path.is_dir():
        raise RunError(f"output {path} is a directory; give a file path")
    try:
        if path.exists():
            with path.open("a"):  # opening to append changes neither contents nor mtime
                pass
        else:
            with tempfile.NamedTemporaryFile(dir=path.parent, prefix=".write-test-"):
                pass
    except OSError as err:
        raise RunError(f"output {path} is not writable ({err.strerror or err})") from None
    return path


def read_metrics(run_dir: str | Path) -> list[dict[str, Any]]:
    """All rows of ``RUN/metrics.jsonl``."""
    return RunDir(run_dir).read_metrics()


__all__ = ["RunDir", "RunError", "check_writable_file", "final_step", "read_metrics"]
