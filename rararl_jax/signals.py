"""Stopping a training run by a signal: Ctrl-C (SIGINT) and SIGTERM (``kill``, Slurm before a preemption).

The first signal asks the host loop to stop after the running chunk (it then
saves a checkpoint and the command exits with 128 + the signal: 130, 143);
a second one stops at once, raising :class:`Stop` (the previous checkpoint
stays intact). A SIGTERM also starts a grace timer (:data:`GRACE_ENV`,
default :data:`DEFAULT_GRACE_S` seconds): a chunk still running when it runs
out is abandoned, and the process exits with 143 at once, as Slurm would kill
it a little later anyway (its KillWait). A chunk should take well under the
grace time for a SIGTERM to save it.

A leaf module: it imports nothing of the package.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from typing import Any, Callable

GRACE_ENV = "RARARL_STOP_GRACE_S"
DEFAULT_GRACE_S = 60.0
_WHAT = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM"}


class Stop(KeyboardInterrupt):
    """A stop at once, asked by a signal: Ctrl-C's KeyboardInterrupt, or the same for SIGTERM.

    A subclass of KeyboardInterrupt, so that code that cleans up after a
    Ctrl-C does the same after a SIGTERM; ``status`` is the exit status (128 + signal).
    """

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)

    @property
    def status(self) -> int:
        return 128 + self.signum


def grace_seconds() -> float:
    """How long a SIGTERM waits for the running chunk (:data:`GRACE_ENV`, else :data:`DEFAULT_GRACE_S`)."""
    text = os.environ.get(GRACE_ENV)
    try:
        return float(text) if text else DEFAULT_GRACE_S
    except ValueError:
        return DEFAULT_GRACE_S


class Interrupt:
    """SIGINT and SIGTERM handler of the chunk loop: the first signal asks the loop to stop after this chunk.

    ``requested`` is the signal number asked for (None: none yet); a second signal raises :class:`Stop`.
    """

    def __init__(self, log: Callable[[str], None], grace_s: float | None = None):
        self.requested: int | None = None
        self._log = log
        self._grace = grace_seconds() if grace_s is None else grace_s
        self._old: dict[int, Any] = {}
        self._timer: threading.Timer | None = None

    def __enter__(self) -> Interrupt:
        for sig in _WHAT:
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread (e.g. some notebook runners)
                pass
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested is not None:
            raise Stop(signum)
        self.requested = int(signum)
        what = _WHAT.get(signum, signal.Signals(signum).name)
        if signum == signal.SIGTERM:
            self._log(f"SIGTERM: finishing this chunk, then saving a checkpoint (within {self._grace:g}s, "
                      "or a second signal: stop at once)")
            self._timer = threading.Timer(self._grace, self._out_of_time)
            self._timer.daemon = True
            self._timer.start()
        else:
            self._log(f"{what}: finishing this chunk, then saving a checkpoint (Ctrl-C again to abort)")

    def _out_of_time(self) -> None:
        self._log(f"SIGTERM: the chunk did not finish within {self._grace:g}s; stopping at once "
                  "(the last checkpoint stays)")
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(128 + signal.SIGTERM)

    def done(self) -> None:
        """The stop asked for is done (its checkpoint saved): no grace timer may end the process any more."""
        if self._timer is not None:
            self._timer.cancel()

    def __exit__(self, *exc: Any) -> bool:
        self.done()
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


__all__ = ["DEFAULT_GRACE_S", "GRACE_ENV", "Interrupt", "Stop", "grace_seconds"]
