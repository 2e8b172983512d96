"""Weights & Biases in offline mode: the files exist and hold the metrics rows, one wandb run per seed,
resumed under the same id, the figures at the end."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("wandb")

from rararl_jax import tblog, tracking  # noqa: E402
from rararl_jax.config import load_config, save_config  # noqa: E402
from rararl_jax.rundir import RunDir, read_metrics  # noqa: E402


def _rows(seed: int, steps) -> list[dict]:
    return [{"seed": seed, "step": s, "config": "bsdqn", "scale": "smoke", "chunk": i + 1,
             "episode_return": -1.5 * (i + 1) + seed, "protagonist_loss": 0.25 / (i + 1), "catastrophe": float("nan"),
             "adversary_steps": 0} for i, s in enumerate(steps)]


def _offline(folder: Path) -> list[dict]:
    return [tracking.read_offline(p) for p in sorted((folder / "wandb").glob("offline-run-*"))]


def _history(runs: list[dict], run_id: str) -> dict[int, dict]:
    return {h["_step"]: {k: v for k, v in h.items() if k != "_step"}
            for r in runs if r["id"] == run_id for h in r["history"]}


def test_offline_runs_hold_the_rows_one_run_per_seed_and_a_resume_continues_the_same_run(tmp_path):
    config = load_config("bsdqn", "smoke")
    run = RunDir(tmp_path / "bsdqn+seeds2-3")
    run.path.mkdir()
    save_config(config, run.config_file)
    track = tracking.Tracking("rararl-test", mode="offline", group="repro")
    first = {2: _rows(2, [160, 320]), 3: _rows(3, [160, 320])}
    (sink,) = track.sinks(config, run)
    sink.write(first[2][:1] + first[3][:1])
    sink.write(first[2][1:] + first[3][1:])
    sink.close()
    ids = json.loads((run.path / tracking.STATE_FILE).read_text())["runs"]
    assert sorted(ids) == ["2", "3"] and ids["2"] != ids["3"]

    # A resumed launch: the same wandb run (id) continues with the next rows.
    (again,) = track.sinks(config, run, purge=321)
    again.write(_rows(2, [160, 320, 480])[2:])
    again.close()
    (run.path / "training.png").write_bytes(_png())
    track.log_training_figure(run.path)
    track.log_training_figure(run.path)  # once per seed: the second call logs nothing

    runs = _offline(run.path)
    assert {r["id"] for r in runs} == set(ids.values())
    assert len(runs) == 2 + 1 + 2  # two seeds, one resumed launch of seed 2, one figure launch per seed
    assert {(r["group"], r["job_type"]) for r in runs} == {("repro", "bsdqn")}
    assert runs[0]["config"]["seed"] in (2, 3) and runs[0]["config"]["train"]["total_steps"] == 480
    for seed, rows in ((2, _rows(2, [160, 320, 480])), (3, first[3])):
        logged = _history(runs, ids[str(seed)])
        figures = [v["training"] for v in logged.values() if "training" in v]
        assert len(figures) == 1 and figures[0]["_type"] == "image-file"
        scalars = {s: v for s, v in logged.items() if "training" not in v}
        assert sorted(scalars) == [r["step"] for r in rows]
        for row in rows:  # exactly what TensorBoard gets: the same tags, the NaN left out
            want = tblog.scalars(row)
            assert scalars[row["step"]] == pytest.approx(want) and "episode/catastrophe" not in want


@pytest.mark.slow
def test_train_with_wandb_offline_logs_every_metrics_row_and_the_figure(tmp_path):
    from rararl_jax.cli import train_main

    out = tmp_path / "run"
    assert train_main(["--config", "bsdqnadv", "--scale", "smoke", "--seeds", "2", "--out", str(out),
                       "--wandb", "rararl-test", "--wandb-mode", "offline"]) == 0
    ids = json.loads((out / tracking.STATE_FILE).read_text())["runs"]
    runs = _offline(out)
    assert {r["group"] for r in runs} == {"run"} and {r["job_type"] for r in runs} == {"bsdqnadv"}
    for row in read_metrics(out):
        logged = _history(runs, ids[str(row["seed"])])[row["step"]]
        want = tblog.scalars(row)
        assert set(logged) == set(want)
        for tag, value in want.items():
            assert math.isclose(logged[tag], value, rel_tol=1e-12), tag
    assert all(any("training" in h for h in _history(runs, i).values()) for i in ids.values())


def _png() -> bytes:
    from PIL import Image
    import io

    buf = io.BytesIO()
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(buf, format="PNG")
    return buf.getvalue()
