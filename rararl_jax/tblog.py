"""TensorBoard event files of a run: what metrics.jsonl holds, one series per seed and agent.

The host loop (:mod:`rararl_jax.runner`) hands every chunk's metrics rows to an
:class:`EventLog` as well as to ``metrics.jsonl``. Each seed gets its own event
folder, ``RUN/tensorboard/seed_S/`` (a TensorBoard "run", so seeds and run
directories overlay in one chart), written by tensorboardX; the x axis is the
env step (``step``). Tags group by agent and kind (:func:`tag`):

* ``protagonist/{loss, q, epsilon, steps, updates}``, ``adversary/{...}`` (the same), ``random/steps``;
* ``episode/{return, total_progress, pure_progress, catastrophe, length, count}``;
* ``env/{step_reward, damage}``, ``speed/{steps_per_s, wall_seconds}``, ``train/iterations``.

``tensorboard --logdir runs/`` shows the runs below ``runs/`` while they train
(the writer flushes after every chunk). metrics.jsonl stays the source of
truth for the project's own figures; a resumed run hides the events written
after its checkpoint (tensorboardX's ``purge_step``), as metrics.jsonl drops
those rows.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Iterable, Mapping

NOT_SCALARS = ("config", "scale", "chunk", "seed", "step")
"""metrics.jsonl keys that are not series: labels, and the step that is the x axis."""

AGENTS = ("protagonist", "adversary", "random")
_TAGS = {
    "epsilon": "protagonist/epsilon",
    "episode_return": "episode/return",
    "total_progress": "episode/total_progress",
    "pure_progress": "episode/pure_progress",
    "catastrophe": "episode/catastrophe",
    "episode_length": "episode/length",
    "episodes": "episode/count",
    "step_reward": "env/step_reward",
    "damage": "env/damage",
    "steps_per_s": "speed/steps_per_s",
    "wall_seconds": "speed/wall_seconds",
}
FLUSH_SECONDS = 5  # the writer thread's own flush period; :meth:`EventLog.write` flushes after each chunk too


def tag(key: str) -> str:
    """The TensorBoard tag of a metrics.jsonl key (``adversary_loss`` -> ``adversary/loss``)."""
    if key in _TAGS:
        return _TAGS[key]
    for agent in AGENTS:
        if key.startswith(agent + "_"):
            return f"{agent}/{key[len(agent) + 1:]}"
    return f"train/{key}"


def scalars(row: Mapping[str, Any]) -> dict[str, float]:
    """``{tag: value}`` of one metrics row: its finite numbers, without :data:`NOT_SCALARS`."""
    out = {}
    for key, value in row.items():
        if key in NOT_SCALARS or isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        if math.isfinite(value):
            out[tag(key)] = float(value)
    return out


def seed_folder(directory: str | Path, seed: int) -> Path:
    """The event folder of ``seed`` below a run's ``tensorboard/`` folder."""
    return Path(directory) / f"seed_{int(seed)}"


class EventLog:
    """Writes metrics rows as TensorBoard scalars, one event folder per seed.

    Args:
      directory: the run's ``tensorboard/`` folder (created).
      purge_step: for a resumed run, the first step after its checkpoint: TensorBoard
        hides the events of earlier launches at this step and later (None: a fresh run).
    """

    def __init__(self, directory: str | Path, purge_step: int | None = None):
        self.directory = Path(directory)
        self.purge_step = purge_step
        self._writers: dict[int, Any] = {}

    def _writer(self, seed: int) -> Any:
        if seed not in self._writers:
            from tensorboardX import SummaryWriter  # imported on first use: ~1 s

            # tensorboardX names a file by the second it was opened and truncates a file of that name:
            # the nanosecond suffix keeps a launch in the same second from overwriting the previous one's,
            # and sorts after it, as TensorBoard's reader needs.
            self._writers[seed] = SummaryWriter(str(seed_folder(self.directory, seed)), purge_step=self.purge_step,
                                                flush_secs=FLUSH_SECONDS, filename_suffix=f".{time.time_ns()}")
        return self._writers[seed]

    def write(self, rows: Iterable[Mapping[str, Any]]) -> None:
        """Add each row's :func:`scalars` at its ``step`` to its seed's events, then flush."""
        touched = set()
        for row in rows:
            writer = self._writer(int(row["seed"]))
            for name, value in scalars(row).items():
                writer.add_scalar(name, value, global_step=int(row["step"]))
            touched.add(int(row["seed"]))
        for seed in touched:
            self._writers[seed].flush()

    def close(self) -> None:
        """Write everything still queued and close the event files."""
        for writer in self._writers.values():
            writer.close()
        self._writers.clear()

    def __enter__(self) -> EventLog:
        return self

    def __exit__(self, *exc: Any) -> bool:
        self.close()
        return False


__all__ = ["AGENTS", "EventLog", "NOT_SCALARS", "scalars", "seed_folder", "tag"]
