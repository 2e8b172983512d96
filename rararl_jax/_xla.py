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
so that a second launch of the same program skips compiling. JAX only knows
whether a program is in its cache once it has lowered it; to say so before
compiling (the trainer's start-up line), the project keeps a small index of
its own beside JAX's files (:data:`INDEX_NAME`): :func:`program_fingerprint`
(what the program is built from: the config, sizes, jax/jaxlib, backend,
devices, compiler options and the package's source) to the cache files its
compile added (:func:`remember_program`, :func:`program_cached`; :class:`CacheWatch`
tells a load from a fresh compile). Any change to the package's source counts as
a new program, so a developer's edit may be announced as a fresh compile and then
load in seconds; never the other way round.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Callable, Iterable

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


INDEX_NAME = "rararl_programs.json"
"""The project's index in the cache folder: program fingerprint -> JAX cache files of that program."""


def _source_digest() -> str:
    """sha256 of the package's Python source (what the programs are traced from)."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def program_fingerprint(*parts: Any) -> str:
    """A hex digest of ``parts`` (JSON-able: a config as a dict, sizes) and of everything else a
    compiled program depends on: jax and jaxlib, the backend and devices, :func:`compiler_options`,
    ``XLA_FLAGS`` and the package's source."""
    devices = [f"{d.platform}:{getattr(d, 'device_kind', '')}" for d in jax.devices()]
    payload = json.dumps([parts, jax.__version__, jaxlib.__version__, jax.default_backend(), devices,
                          compiler_options(), os.environ.get("XLA_FLAGS", ""), _source_digest()],
                         sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()


def cache_files(cache: Path | None) -> set[str]:
    """Names of JAX's files in the cache folder (the project's index and temporary files left out)."""
    if cache is None or not Path(cache).is_dir():
        return set()
    return {p.name for p in Path(cache).iterdir()
            if p.is_file() and p.name != INDEX_NAME and not p.name.startswith(".")}


def _index(cache: Path) -> dict[str, list[str]]:
    try:
        saved = json.loads((Path(cache) / INDEX_NAME).read_text())
    except (OSError, ValueError):
        return {}
    return saved if isinstance(saved, dict) else {}


UNKNOWN_FILES = "*"
"""Index entry of a program that loaded from the cache before the index knew it: its files are unknown."""


def program_cached(cache: Path | None, fingerprint: str) -> bool:
    """Whether the program of ``fingerprint`` is in ``cache``, as far as the index knows: it was
    compiled into it (and those files are still there) or loaded from it."""
    if cache is None:
        return False
    files = _index(cache).get(fingerprint)
    if not files:
        return False
    return files == [UNKNOWN_FILES] or all((Path(cache) / name).is_file() for name in files)


def remember_program(cache: Path | None, fingerprint: str, new_files: Iterable[str], loaded: bool = False) -> None:
    """Record what compiling the program of ``fingerprint`` left in ``cache``: the files it added, or,
    when it ``loaded`` from the cache and the index does not know it yet, :data:`UNKNOWN_FILES`."""
    if cache is None:
        return
    index = _index(cache)
    new_files = sorted(new_files)
    if new_files:
        index[fingerprint] = new_files
    elif loaded and fingerprint not in index:
        index[fingerprint] = [UNKNOWN_FILES]
    else:
        return
    tmp = Path(cache) / f".{INDEX_NAME}.{os.getpid()}.tmp"
    try:
        tmp.write_text(json.dumps(index, indent=0, sort_keys=True))
        os.replace(tmp, Path(cache) / INDEX_NAME)
    except OSError:
        pass  # a read-only cache: the start-up line then cannot tell, nothing else changes


class CacheWatch:
    """Watches one compile (a ``with`` block): whether JAX loaded it from its persistent cache
    (its ``/jax/compilation_cache/cache_hits`` event, this process only), and which files named
    ``{module}-*`` it added to ``cache`` (other processes may share the folder).

    Attributes (after the block):
      loaded: True when the program came from the cache.
      added: names of the cache files of ``module`` that appeared during the block.
    """

    def __init__(self, cache: Path | None, module: str):
        self.cache, self.module = cache, module
        self.loaded, self.added = False, set()
        self._before: set[str] = set()

    def _listen(self, event: str, **_kwargs: Any) -> None:
        if event == "/jax/compilation_cache/cache_hits":
            self.loaded = True

    def __enter__(self) -> CacheWatch:
        self._before = cache_files(self.cache)
        jax.monitoring.register_event_listener(self._listen)
        return self

    def __exit__(self, *exc: Any) -> bool:
        jax.monitoring.unregister_event_listener(self._listen)
        self.added = {f for f in cache_files(self.cache) - self._before if f.startswith(self.module + "-")}
        return False
