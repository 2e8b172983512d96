"""What a benchmark prints about its run: the date, the machine, the versions, the load average."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from pathlib import Path


def load_avg() -> str:
    """The 1, 5 and 15 minute load averages, as ``/proc/loadavg`` gives them."""
    try:
        return " ".join(open("/proc/loadavg").read().split()[:3])
    except OSError:
        return "?"


def header(argv: list[str] | None = None) -> None:
    """Print the date, machine, CPU, Python and JAX versions, load, command line, git commit, XLA options."""
    import jax

    from rararl_jax._xla import describe

    cpu = "?"
    try:
        cpu = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent).stdout.strip() or "?"
    except OSError:
        rev = "?"
    argv = sys.argv[1:] if argv is None else argv
    print(f"{time.strftime('%Y-%m-%d %H:%M:%S %Z')}  {platform.machine()}, {os.cpu_count()} CPUs ({cpu}), "
          f"python {platform.python_version()}, jax {jax.__version__}, load avg {load_avg()}")
    print(f"command: python {' '.join([sys.argv[0]] + list(argv))}")
    print(f"git {rev}; {describe()}", flush=True)


def footer() -> None:
    """Print when the benchmark ended and the load then."""
    print(f"\ndone {time.strftime('%Y-%m-%d %H:%M:%S %Z')}, load avg {load_avg()}")
