"""Where a result came from: the checkout's commit, the machine, and the wall time per phase.

:func:`commit` and :func:`machine` go into every results folder's ``meta.json`` (``reproduce``,
the lambda sweep); :class:`WallClock` sums the seconds an output folder cost over invocations,
so a killed and resumed run still reports its whole cost.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from pathlib import Path

import jax


class WallClock:
    """Seconds spent on one output folder per phase, summed over invocations (kept in a JSON file).

    ``phase(name)`` starts a phase (ending the previous one); ``tick()`` writes
    the running sums, so a kill loses at most the time since the last tick.
    """

    def __init__(self, path: Path):
        self.path = path
        self.spent: dict[str, float] = json.loads(path.read_text()) if path.exists() else {}
        self._phase: str | None = None
        self._since = self._base = 0.0

    def phase(self, name: str) -> None:
        self.tick()
        self._phase, self._since, self._base = name, time.perf_counter(), self.spent.get(name, 0.0)

    def tick(self) -> None:
        if self._phase is None:
            return
        self.spent[self._phase] = self._base + time.perf_counter() - self._since
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        tmp.write_text(json.dumps(self.spent, indent=1))
        os.replace(tmp, self.path)

    def total(self) -> float:
        self.tick()
        return sum(self.spent.values())

    def training(self) -> dict[str, float]:
        return {k.split("/", 1)[1]: v for k, v in self.spent.items() if k.startswith("train/")}


def commit() -> str:
    """The package checkout's git commit (12 hex digits, ``+dirty`` with uncommitted changes), or "unknown"."""
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "-C", str(here), "rev-parse", "--short=12", "HEAD"], check=True,
                              capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                               check=True, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def moved(started_at: str) -> list[str]:
    """A note when the checkout changed while the reproduction ran (``commit`` is the one it started from)."""
    now = commit()
    return [] if now == started_at else [f"the checkout moved to {now} while this reproduction ran"]


def machine() -> str:
    return (f"{platform.machine()}, {os.cpu_count()} CPU cores, JAX {jax.__version__} "
            f"on {jax.devices()[0].platform}")


__all__ = ["WallClock", "commit", "machine", "moved"]
