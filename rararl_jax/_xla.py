"""XLA flags the project sets for itself, before JAX initialises its backend.

On CPU, XLA's YNN fusion of dot/convolution ops roughly doubles the speed of
the Nature-DQN update on a 2-core machine (see docs/perf_update.md, which also
lists the other flags and conv formulations tried and why none was kept). Fusing
elementwise/reduce ops as well slows the software rasteriser, so only ``dot``
is enabled. A user who sets ``--xla_cpu_experimental_ynn_fusion_type`` in
``XLA_FLAGS`` themselves keeps their own value; ``RARARL_NO_XLA_FLAGS=1``
disables this module entirely.
"""

from __future__ import annotations

import os

_FLAG = "--xla_cpu_experimental_ynn_fusion_type"
_DEFAULT = f"{_FLAG}=dot"


def configure_xla_flags() -> None:
    """Append the project's default CPU flags to ``XLA_FLAGS`` unless already set."""
    if os.environ.get("RARARL_NO_XLA_FLAGS"):
        return
    flags = os.environ.get("XLA_FLAGS", "")
    if _FLAG not in flags:
        os.environ["XLA_FLAGS"] = (flags + " " + _DEFAULT).strip()
