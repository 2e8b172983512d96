"""benchmarks/gpu_check.py in its smoke mode: every section runs on CPU with tiny sizes and
writes its numbers under --out (the GPU run itself needs a GPU; docs/performance.md)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_gpu_check_smoke_writes_every_section(tmp_path):
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop("OUT", None)
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "gpu_check.py"), "--smoke", "--out", str(tmp_path)],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=900)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    numbers = json.loads((tmp_path / "gpu_check.json").read_text())
    assert numbers["mode"] == "smoke" and numbers["backend"] == "cpu"
    assert [r["envs"] for r in numbers["pixel_env"]] == [2, 4]
    for r in numbers["pixel_env"]:
        assert r["steps_per_s"] > 0 and r["compile_s"] > 0
    assert numbers["pixel_update"]["updates_per_s"] > 0 and numbers["pixel_update"]["heads"] == 10
    e2e = numbers["end_to_end"]
    assert e2e["steps_per_s"] > 0 and e2e["steps"] > 0
    assert e2e["protagonist_updates"] > 0 and e2e["adversary_updates"] > 0  # xi = 0: both agents learn
    text = (tmp_path / "gpu_check.txt").read_text()
    assert text.splitlines()[0].startswith("# gpu_check") and "# done in" in text
    printed = proc.stdout.splitlines()
    assert all(line in printed for line in text.splitlines())  # the file holds what was printed
