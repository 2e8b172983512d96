"""The core never loads the cluster extra: importing rararl_jax and every module but the launcher and the
tracker leaves submitit and wandb out of sys.modules (they are optional: pip install 'rararl_jax[cluster]')."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXTRA = ("rararl_jax.launch", "rararl_jax.tracking")

_PROBE = """
import importlib, json, pkgutil, sys
import rararl_jax
names = sorted(m.name for m in pkgutil.walk_packages(rararl_jax.__path__, "rararl_jax."))
skip = set(sys.argv[1:]) | {"rararl_jax.__main__"}  # __main__ runs the trainer when imported
for name in names:
    if name not in skip:
        importlib.import_module(name)
print(json.dumps({"imported": [n for n in names if n in sys.modules],
                  "extras": sorted(m for m in sys.modules if m.split(".")[0] in ("submitit", "wandb"))}))
"""


def test_the_core_imports_neither_submitit_nor_wandb():
    proc = subprocess.run([sys.executable, "-c", _PROBE, *EXTRA], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    seen = json.loads(proc.stdout.strip().splitlines()[-1])
    assert {"rararl_jax.runner", "rararl_jax.reproduce", "rararl_jax.cli", "rararl_jax.train_cli",
            "rararl_jax.reproduce_cli", "rararl_jax.cliutil"} <= set(seen["imported"])
    assert not set(EXTRA) & set(seen["imported"])
    assert seen["extras"] == [], seen["extras"]


def test_the_launcher_and_the_tracker_do_load_them_once_used():
    """The probe above can fail: the modules that use the extra import it where they need it."""
    code = ("import sys; from rararl_jax import launch, tracking; "
            "launch.slurm_parameters(launch.Options('slurm'), 'x'); tracking._wandb(); "
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'submitit', 'wandb'}))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "['submitit', 'wandb']"
