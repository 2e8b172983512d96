"""rararl_jax: Risk Averse Robust Adversarial RL in pure JAX.

Pan, Seita, Gao, Canny, "Risk Averse Robust Adversarial Reinforcement
Learning", ICRA 2019, reimplemented end to end in JAX on a JAX driving
simulator. See README.md and docs/.
"""

from rararl_jax._xla import configure_xla_flags as _configure_xla_flags

_configure_xla_flags()

__version__ = "0.1.0"
