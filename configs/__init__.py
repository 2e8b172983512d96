"""The YAML configurations, installed as the package ``rararl_jax.configs``.

``NAME.yaml`` is one of the six algorithm configurations and
``scales/SCALE.yaml`` a size preset (see :mod:`rararl_jax.config`). This
folder is their only copy: ``pyproject.toml`` maps the package
``rararl_jax.configs`` onto it, and ``rararl_jax.config`` reads the files with
:mod:`importlib.resources`, so a checkout, an editable install and a wheel
all load the same files.
"""
