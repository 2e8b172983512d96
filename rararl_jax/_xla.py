"""XLA settings for the project's own jitted programs: compiler options and the compilation cache.

The option is ``xla_cpu_experimental_ynn_fusion_type=dot``: jaxlib already
hands single dots to its YNN library by default; the option also fuses
chains of dots (and their operands) into one YNN subgraph. Whether the
project turns it on depends on the jaxlib version (:data:`MEASURED`), since
an option XLA does not know is an error (``No such compile option``) and its
effect changes between releases:

* jaxlib 0.10: on. It speeds up the pixel update and pixel training by a
  few percent. Its YNN dot path returns garbage when the right-hand operand
  of a dot is a broadcast scalar constant (``x @ jnp.zeros((k, n))`` inside
  ``jit``); the project's programs have no such dot (the agent update gives
  the same result with and without the option, tests/test_xla_options.py).
* jaxlib 0.12: on. Same name, same effect (a chain of dots becomes one YNN
  fusion), the miscompile is fixed, and the pixel update is again a few
  percent faster with it, state programs within noise.
* any other jaxlib: off (plain ``jax.jit``), until it is measured and added
  to :data:`MEASURED`.

Measurements: docs/performance.md ("The XLA:CPU option per jaxlib") and
docs/perf_update.md. Fusing elementwise/reduce ops as well slows the
software rasteriser, so only ``dot`` is enabled.

The option is passed per program (:func:`jit`, ``jax.jit(...,
compiler_options=...)``), never through the process-wide ``XLA_FLAGS``, so
importing ``rararl_jax`` leaves every other jitted program alone.
``RARARL_NO_XLA_FLAGS=1`` disables the option, and so does a user's own
``--xla_cpu_experimental_ynn_fusion_type`` in ``XLA_FLAGS`` (theirs applies).

:func:`enable_compilation_cache` turns on JAX's persistent compilation cache,
so that a second launch of the same program skips compiling.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable

import jax
import jaxlib

_FLAG = "xla_cpu_experimental_ynn_fusion_type"
_VALUE = "LIBRARY_FUSION_TYPE_DOT"  # the enum name; "dot" is the XLA_FLAGS spelling

MEASURED: dict[tuple[int, int], bool] = {
    (0, 10): True,
    (0, 12): True,
}
"""jaxlib (major, minor) -> whether the project compiles with the option there (see above)."""


def jaxlib_version() -> tuple[int, int]:
    """(major, minor) of the installed jaxlib."""
    major, minor = jaxlib.__version__.split(".")[:2]
    return int(major), int(minor)


def compiler_options() -> dict[str, str]:
    """The XLA compiler options the project compiles its programs with.

    ``{"xla_cpu_experimental_ynn_fusion_type": "LIBRARY_FUSION_TYPE_DOT"}`` on
    the CPU backend with a jaxlib that :data:`MEASURED` turns it on for;
    ``{}`` with any other jaxlib, on other backends, with
    ``RARARL_NO_XLA_FLAGS`` set, or when ``XLA_FLAGS`` already names the option.
    """
    if os.environ.get("RARARL_NO_XLA_FLAGS") or _FLAG in os.environ.get("XLA_FLAGS", ""):
        return {}
    if not MEASURED.get(jaxlib_version(), False):
        return {}
    if jax.default_backend() != "cpu":
        return {}
    return {_FLAG: _VALUE}


def jit(fun: Callable[..., Any], **kwargs: Any) -> Any:
    """``jax.jit(fun, **kwargs)`` compiled with :func:`compiler_options`.

    Use it for programs built from this package (a training chunk, an
    evaluation, an update in a loop of your own) to get the speed the
    benchmarks measure; plain ``jax.jit`` gives the same results, slower on
    CPU. ``compiler_options`` in ``kwargs`` are merged over the project's.
    """
    opts = {**compiler_options(), **kwargs.pop("compiler_options", {})}
    return jax.jit(fun, compiler_options=opts or None, **kwargs)


def describe() -> str:
    """One line naming the XLA configuration in force: jaxlib, ``XLA_FLAGS`` and
    :func:`compiler_options` (for benchmark headers)."""
    return (f"jaxlib {jaxlib.__version__}, XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}, "
            f"jit options {compiler_options()}")


def default_cache_dir() -> Path:
    """Where JAX's persistent compilation cache lives (``RARARL_CACHE_DIR`` overrides)."""
    env = os.environ.get("RARARL_CACHE_DIR")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "rararl_jax" / "xla"


def enable_compilation_cache(path: Path | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache in ``path`` (default :func:`default_cache_dir`).

    Returns:
      The cache folder, or None when it cannot be created (then nothing changes).
    """
    path = default_cache_dir() if path is None else Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
