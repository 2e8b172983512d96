"""rararl_jax: Risk Averse Robust Adversarial RL in pure JAX.

Pan, Seita, Gao, Canny, "Risk Averse Robust Adversarial Reinforcement
Learning", ICRA 2019, reimplemented end to end in JAX on a JAX driving
simulator. See README.md and docs/.

:func:`rararl_jax.jit` is ``jax.jit`` with the XLA:CPU compiler options the
project's own programs are compiled with (see :mod:`rararl_jax._xla`).
"""

from rararl_jax._xla import compiler_options, jit

__all__ = ["compiler_options", "jit"]

__version__ = "0.1.0"
