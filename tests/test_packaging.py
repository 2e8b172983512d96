"""Packaging: what a built wheel holds, and that it loads every config outside the source tree.

An editable install (the README's ``pip install -e .``) reads the checkout,
so it cannot show package data missing from a wheel. These tests build the
wheel in-process with setuptools (no network, a few seconds) and import the
package from the wheel file itself. ``.ci/run`` also installs the wheel in a
fresh venv and trains and evaluates from it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from rararl_jax.config import CONFIG_NAMES, SCALE_NAMES

ROOT = Path(__file__).resolve().parents[1]
# What the build reads: pyproject.toml (and the README it names), the package, the configs.
_BUILD_INPUTS = ("pyproject.toml", "README.md", "rararl_jax", "configs")


def _pyproject() -> dict:
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_top_level_configs_is_the_one_copy_of_the_yaml_files():
    configs = ROOT / "configs"
    assert configs.is_dir() and not configs.is_symlink()
    for name in CONFIG_NAMES:
        assert (configs / f"{name}.yaml").is_file() and not (configs / f"{name}.yaml").is_symlink(), name
    for scale in SCALE_NAMES:
        assert (configs / "scales" / f"{scale}.yaml").is_file(), scale
    assert not [p for p in configs.rglob("*") if p.is_symlink()]
    assert not list((ROOT / "rararl_jax").rglob("*.yaml")), "YAML configs belong in configs/ only"


def test_pyproject_lists_every_package():
    # The package list is explicit (rararl_jax.configs maps onto configs/), so a new
    # subpackage must be added to it or the wheel silently lacks it.
    tool = _pyproject()["tool"]["setuptools"]
    code = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "rararl_jax").rglob("__init__.py")}
    data = {".".join(("rararl_jax", *p.relative_to(ROOT).parts)) for p in (ROOT / "configs").rglob("*")
            if p.is_dir() and p.name != "__pycache__"} | {"rararl_jax.configs"}
    assert code | data == set(tool["packages"])
    assert tool["package-dir"] == {"rararl_jax.configs": "configs"}
    for pkg in data:
        assert "*.yaml" in tool["package-data"][pkg], pkg


def test_every_imported_third_party_module_is_declared():
    deps = " ".join(_pyproject()["project"]["dependencies"]).lower()
    for module, dist in (("scipy", "scipy>="), ("yaml", "pyyaml>="), ("orbax", "orbax-checkpoint>="),
                         ("tensorboardX", "tensorboardx>="), ("imageio", "imageio>=")):
        uses = any(f"import {module}" in p.read_text() or f"from {module}" in p.read_text()
                   for p in (ROOT / "rararl_jax").rglob("*.py"))
        assert not uses or dist in deps, f"{module} is imported but {dist!r} is not in dependencies"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    pytest.importorskip("setuptools", minversion="77")  # the build-system's requirement (SPDX license)
    src = tmp_path_factory.mktemp("src")
    for name in _BUILD_INPUTS:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, symlinks=True, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(path, src / name)
    dist = tmp_path_factory.mktemp("dist")
    proc = subprocess.run(
        [sys.executable, "-c", f"from setuptools import build_meta; print(build_meta.build_wheel({str(dist)!r}))"],
        cwd=src, capture_output=True, text=True,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return dist / proc.stdout.strip().splitlines()[-1]


def test_wheel_holds_every_config_and_module(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in CONFIG_NAMES:
        assert f"rararl_jax/configs/{name}.yaml" in names, name
    for scale in SCALE_NAMES:
        assert f"rararl_jax/configs/scales/{scale}.yaml" in names, scale
    for path in (ROOT / "rararl_jax").rglob("*.py"):
        assert path.relative_to(ROOT).as_posix() in names, path
    assert "rararl_jax/configs/__init__.py" in names
    assert not [n for n in names if n.startswith(("configs/", "tests/", "notebooks/"))]


def test_wheel_loads_every_config_outside_the_source_tree(wheel, tmp_path):
    # The wheel is a zip: put it first on sys.path, so the package and its data come
    # from it (not from the checkout or an editable install).
    code = (
        "import rararl_jax, rararl_jax.config as c, sys; "
        f"assert rararl_jax.__file__.startswith({str(wheel)!r}), rararl_jax.__file__; "
        f"[c.load_config(n, s) for n in {CONFIG_NAMES!r} for s in {SCALE_NAMES!r}]; "
        "print(c.load_config('bsdqn', 'smoke').train.total_steps)"
    )
    env = {**os.environ, "PYTHONPATH": str(wheel)}
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().splitlines()[-1] == "480"


def _notebook_code(path: Path) -> str:
    import json

    return "\n".join("".join(c["source"]) for c in json.loads(path.read_text())["cells"] if c["cell_type"] == "code")


def test_notebook_readme_commands_come_with_the_extra_it_names():
    import re

    text = (ROOT / "notebooks" / "README.md").read_text()
    extras = _pyproject()["project"]["optional-dependencies"]
    named = set(re.findall(r'pip install -e "\.\[([\w,-]+)\]"', text))
    provided = " ".join(dep for group in named for e in group.split(",") for dep in extras[e]).lower()
    for command, dist in (("jupyter lab", "jupyterlab>="), ("jupyter nbconvert", "nbconvert>="),
                          ("nbclient", "nbclient>=")):
        if command in text:
            assert dist in provided, f"notebooks/README.md runs '{command}' but no extra it names ({named}) has {dist}"


def test_notebook_readme_install_line_is_the_install_cells_line():
    import re

    text = (ROOT / "notebooks" / "README.md").read_text()
    assert "OWNER" not in text
    readme_lines = set(re.findall(r"`(%pip install [^`]+)`", text))
    assert readme_lines
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        cell_lines = set(re.findall(r"(%pip install -q -e [^\s']+)", _notebook_code(path)))
        assert readme_lines <= cell_lines, (path.name, readme_lines, cell_lines)


def test_notebook_readme_quotes_the_readme_reproduction_time():
    import re

    readme = (ROOT / "README.md").read_text()
    took = re.search(r"reproduce --scale paper_state --seeds (\d+)` \([^)]*\) took \d+ s \((\d+)h (\d+)m", readme)
    seeds, minutes = took.group(1), int(took.group(2)) * 60 + int(took.group(3))
    text = (ROOT / "notebooks" / "README.md").read_text()
    assert "hours" not in text and f"with {seeds} seeds took {minutes} minutes" in text


def test_ci_runs_the_readme_test_command_and_the_wheel_smoke():
    import re

    readme = (ROOT / "README.md").read_text()
    command = re.search(r"^(pip install -e \"\.\[test\]\" && python -m pytest -q)$", readme, re.M).group(1)
    ci = (ROOT / ".ci" / "run").read_text()
    assert any(line.startswith(command + " ") or line == command for line in ci.splitlines()), command
    smoke = (ROOT / ".ci" / "wheel_smoke").read_text()
    assert "bash .ci/wheel_smoke" in ci
    for step in ("-m build", "-m rararl_jax.train --config bsdqnadvriskaverse --scale smoke",
                 "-m rararl_jax.evaluate", "--adversary wall_seeker", "set -euo pipefail"):
        assert step in smoke, step
