"""The run directory: what counts as checkpoints and as a complete run, metrics rows, saved hparams."""

from __future__ import annotations

import math
import shutil

import numpy as np

from rararl_jax import build
from rararl_jax.config import load_config
from rararl_jax.rundir import RunDir, final_step


def test_a_temporary_folder_left_by_a_kill_counts_for_nothing(tmp_path):
    run = RunDir(tmp_path / "run")
    assert not run.is_run() and not run.has_checkpoints() and not run.is_complete()
    config = load_config("bsdqn", "smoke")
    run.check_writable()
    run.create(config, {"num_seeds": 1, "seeds": [0]}, build.default_hparams(config))
    last = final_step(config)
    (run.checkpoints / f"{last}.orbax-checkpoint-tmp-1").mkdir(parents=True)
    (run.snapshots / f"{last:010d}.orbax-checkpoint-tmp-2").mkdir(parents=True)
    assert run.is_run() and run.checkpoint_steps() == [] and not run.has_checkpoints()
    assert run.snapshot_list() == [] and not run.is_complete()
    (run.checkpoints / str(last)).mkdir()  # a final checkpoint, but its snapshot never completed
    assert run.has_checkpoints() and not run.is_complete()


def test_a_finished_run_is_complete_only_with_its_final_checkpoint_and_snapshot(smoke_runs, tmp_path):
    config = load_config("bsdqn", "smoke")
    last = final_step(config)
    assert last == 480 and RunDir(smoke_runs / "bsdqn").is_complete()
    for victim in ("checkpoints", "snapshots"):
        copy = tmp_path / victim
        shutil.copytree(smoke_runs / "bsdqn", copy)
        name = str(last) if victim == "checkpoints" else f"{last:010d}"
        shutil.rmtree(copy / victim / name)
        run = RunDir(copy)
        assert not run.is_complete() and run.has_checkpoints(), victim


def test_metrics_rows_append_read_and_truncate(tmp_path):
    run = RunDir(tmp_path)
    run.append_metrics([{"chunk": 1, "loss": float("nan")}, {"chunk": 2, "loss": 0.5}])
    run.append_metrics([{"chunk": 3, "loss": math.inf}])
    assert run.read_metrics() == [{"chunk": 1, "loss": None}, {"chunk": 2, "loss": 0.5}, {"chunk": 3, "loss": None}]
    run.truncate_metrics(2)
    assert [r["chunk"] for r in run.read_metrics()] == [1, 2]
    assert RunDir(tmp_path / "none").read_metrics() == []


def test_saved_hparams_round_trip_per_seed(tmp_path):
    config = load_config("bsdqnadvriskaverse", "smoke")
    base = build.default_hparams(config)
    stacked = {name: hp.replace(risk_lambda=np.array([0.0, 0.05, 0.2], np.float32),
                                mask_rate=np.full(3, hp.mask_rate, np.float32)) for name, hp in base.items()}
    run = RunDir(tmp_path / "run")
    run.check_writable()
    run.create(config, {"num_seeds": 3}, stacked)
    back = run.hparams(base, 3)
    assert set(back) == {"protagonist", "adversary"}
    for name in back:
        np.testing.assert_array_equal(back[name].risk_lambda, stacked[name].risk_lambda)
        assert back[name].risk_lambda.dtype == np.float32
    run.hparams_file.unlink()  # a run directory from before hparams.json: the config's, for every seed
    np.testing.assert_array_equal(run.hparams(base, 2)["protagonist"].risk_lambda, np.float32([0.1, 0.1]))


def test_averaged_snapshots_are_the_leafwise_mean_of_the_ones_ending_at_the_step(tmp_path):
    """eval.average_snapshots: load_snapshot(step, average=n) is the mean of the n snapshots ending at
    ``step`` (fewer at the start), in the leaves' own dtype; average=1 is the snapshot itself."""
    import pytest

    run = RunDir(tmp_path / "run")
    for step, value in ((100, 1.0), (200, 2.0), (300, 6.0)):
        run.save_snapshot(step, {"protagonist": {"w": np.full((2, 3), value, np.float32)},
                                 "adversary": {"b": np.array([value, -value], np.float32)}})
    assert run.averaged_steps(300, 2) == [200, 300] and run.averaged_steps(None, 5) == [100, 200, 300]
    assert run.averaged_steps(100, 3) == [100]
    three = run.load_snapshot(300, average=3)
    assert three["protagonist"]["w"].dtype == np.float32
    np.testing.assert_array_equal(three["protagonist"]["w"], np.full((2, 3), 3.0, np.float32))
    np.testing.assert_array_equal(three["adversary"]["b"], np.array([3.0, -3.0], np.float32))
    np.testing.assert_array_equal(run.load_snapshot(200, average=2)["protagonist"]["w"], 1.5)
    np.testing.assert_array_equal(run.load_snapshot(average=1)["protagonist"]["w"], 6.0)
    with pytest.raises(ValueError, match="average must be >= 1"):
        run.load_snapshot(300, average=0)
    with pytest.raises(KeyError, match="no snapshot at step 250"):
        run.load_snapshot(250, average=2)
    # load_evaluated reads the count from a config: paper_state averages 3, smoke reads the snapshot itself
    paper_state, smoke = load_config("bsdqn", "paper_state"), load_config("bsdqn", "smoke")
    assert paper_state.eval.average_snapshots == 3 and smoke.eval.average_snapshots == 1
    np.testing.assert_array_equal(run.load_evaluated(300, paper_state)["protagonist"]["w"], 3.0)
    np.testing.assert_array_equal(run.load_evaluated(200, smoke)["protagonist"]["w"], 2.0)
    with pytest.raises(FileNotFoundError, match="no policy snapshots"):
        RunDir(tmp_path / "empty").averaged_steps(None, 3)
