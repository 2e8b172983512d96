"""The notebooks run top to bottom at smoke scale, and are committed without outputs.

Each notebook's first code cell is its parameters cell (tagged "parameters"); it reads
``RARARL_NB_SCALE`` and ``RARARL_NB_OUT``, which these tests set to ``smoke`` and a temporary folder
before nbclient starts the kernel (the kernel inherits the environment). The kernel runs in
``notebooks/``, as it would for a user. ``02_reproduce_table1`` gets a copy of the session's smoke-scale
runs (``conftest.smoke_results``) in its output folder, so ``reproduce.reproduce`` reuses them and only
evaluates, instead of training all six configs again.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOK_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
EXPECTED = ("01_quickstart.ipynb", "02_reproduce_table1.ipynb", "03_seed_sweep.ipynb")
CELL_TIMEOUT_S = 600


def _read(path: Path):
    return nbformat.read(path, as_version=4)


def _code_cells(nb):
    return [c for c in nb.cells if c.cell_type == "code"]


def test_every_notebook_is_there():
    assert tuple(p.name for p in NOTEBOOKS) == EXPECTED


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_committed_clean_with_a_parameters_cell(path):
    nb = _read(path)
    nbformat.validate(nb)
    assert nb.metadata["kernelspec"]["name"] == "python3"
    cells = _code_cells(nb)
    for i, cell in enumerate(cells):
        assert not cell.get("outputs"), f"{path.name}: code cell {i} has outputs; clear them before committing"
        assert cell.get("execution_count") is None, f"{path.name}: code cell {i} has an execution count"
    params = cells[0]
    assert "parameters" in params.metadata.get("tags", []), f"{path.name}: first code cell is not tagged 'parameters'"
    for name in ("SCALE", "OUT"):
        assert f"\n{name} = " in "\n" + params.source, f"{path.name}: parameters cell does not set {name}"
    assert 'os.environ.get("RARARL_NB_SCALE"' in params.source
    assert 'os.environ.get("RARARL_NB_OUT"' in params.source


def _execute(path: Path, out: Path, monkeypatch) -> float:
    monkeypatch.setenv("RARARL_NB_SCALE", "smoke")
    monkeypatch.setenv("RARARL_NB_OUT", str(out))
    nb = _read(path)
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name="python3",
                                     resources={"metadata": {"path": str(NOTEBOOK_DIR)}})
    t0 = time.perf_counter()
    client.execute()  # raises CellExecutionError, naming the cell, if any cell fails
    seconds = time.perf_counter() - t0
    print(f"{path.name}: executed at smoke scale in {seconds:.0f}s")
    return seconds


def _scale_of(run_dir: Path) -> str:
    import yaml

    return yaml.safe_load((run_dir / "config.yaml").read_text())["scale"]


@pytest.mark.slow
def test_quickstart_runs(tmp_path, monkeypatch):
    _execute(NOTEBOOK_DIR / "01_quickstart.ipynb", tmp_path, monkeypatch)
    run = tmp_path / "bsdqnadvriskaverse-smoke"
    assert _scale_of(run) == "smoke"
    for name in ("training.png", "filmstrip.png", "metrics.jsonl"):
        assert (run / name).stat().st_size > 0, name
    assert (tmp_path / "scripted_filmstrip.png").stat().st_size > 0


@pytest.mark.slow
def test_reproduce_table1_runs(tmp_path, monkeypatch, smoke_results):
    shutil.copytree(smoke_results / "runs", tmp_path / "runs")
    _execute(NOTEBOOK_DIR / "02_reproduce_table1.ipynb", tmp_path, monkeypatch)
    for name in ("curves.jsonl", "table1.md", "table1.csv", "curves_adversarial.png", "filmstrip.png", "index.md"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert json.loads((tmp_path / "meta.json").read_text())["scale"] == "smoke"


@pytest.mark.slow
def test_seed_sweep_runs(tmp_path, monkeypatch):
    _execute(NOTEBOOK_DIR / "03_seed_sweep.ipynb", tmp_path, monkeypatch)
    for name in ("seeds4", "lambda-sweep"):
        run = tmp_path / f"bsdqnrandriskaverse-smoke-{name}"
        assert _scale_of(run) == "smoke"
        assert json.loads((run / "run.json").read_text())["num_seeds"] == 4
        rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
        assert sorted({r["seed"] for r in rows}) == [0, 1, 2, 3]
