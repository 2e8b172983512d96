"""``python -m rararl_jax`` is ``python -m rararl_jax.train``."""

from rararl_jax.cli import train_main

raise SystemExit(train_main())
