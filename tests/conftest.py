"""Shared fixtures. The smoke-scale runs are trained once per session and reused."""

from __future__ import annotations

import pytest

from rararl_jax.config import CONFIG_NAMES, REFERENCE_CONFIGS


@pytest.fixture(scope="session")
def smoke_results(tmp_path_factory):
    """A results folder whose runs/NAME holds every config, and the reference advscripted,
    trained at smoke scale via the CLI (what reproduce trains)."""
    from rararl_jax.cli import train_main

    root = tmp_path_factory.mktemp("results")
    for name in CONFIG_NAMES + REFERENCE_CONFIGS:
        rc = train_main(["--config", name, "--scale", "smoke", "--out", str(root / "runs" / name)])
        assert rc == 0, name
    return root


@pytest.fixture(scope="session")
def smoke_runs(smoke_results):
    return smoke_results / "runs"
