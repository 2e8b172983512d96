"""``python -m rararl_jax`` is ``python -m rararl_jax.train``."""

from rararl_jax.cliutil import exit_with
from rararl_jax.train_cli import main

exit_with(main)
