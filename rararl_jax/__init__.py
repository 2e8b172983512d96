"""rararl_jax: Risk Averse Robust Adversarial RL in pure JAX.

Pan, Seita, Gao, Canny, "Risk Averse Robust Adversarial Reinforcement
Learning", ICRA 2019, reimplemented end to end in JAX on a JAX driving
simulator. See README.md and docs/architecture.md.

:func:`rararl_jax.jit` is ``jax.jit`` with the XLA:CPU compiler options the
project's own programs are compiled with, and
:func:`rararl_jax.enable_compilation_cache` turns on JAX's persistent
compilation cache (see :mod:`rararl_jax._xla`).
"""

from rararl_jax._xla import compiler_options, enable_compilation_cache, jit

__all__ = ["compiler_options", "enable_compilation_cache", "jit"]

__version__ = "0.1.0"
