"""TensorBoard events: written beside metrics.jsonl, read back here with a reader of our own."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from rararl_jax import tblog
from rararl_jax.rundir import RunDir


def test_tags_group_each_agent_and_kind():
    assert tblog.tag("adversary_loss") == "adversary/loss"
    assert tblog.tag("protagonist_q") == "protagonist/q"
    assert tblog.tag("epsilon") == "protagonist/epsilon"
    assert tblog.tag("adversary_epsilon") == "adversary/epsilon"
    assert tblog.tag("random_steps") == "random/steps"
    assert tblog.tag("catastrophe") == "episode/catastrophe"
    assert tblog.tag("iterations") == "train/iterations"
    row = {"config": "x", "seed": 0, "step": 10, "chunk": 1, "catastrophe": None, "adversary_loss": float("nan"),
           "protagonist_loss": 0.5, "episodes": 3}
    assert tblog.scalars(row) == {"protagonist/loss": 0.5, "episode/count": 3.0}


def test_a_smoke_run_writes_every_metric_of_every_seed_as_events(smoke_runs, read_scalars):
    run = RunDir(smoke_runs / "bsdqnadvriskaverse")
    rows = run.read_metrics()
    assert sorted(p.name for p in run.tensorboard.iterdir()) == [f"seed_{s}" for s in run.seeds()]
    events = read_scalars(tblog.seed_folder(run.tensorboard, rows[0]["seed"]))
    expected: dict[str, dict[int, float]] = defaultdict(dict)
    for r in rows:
        for name, value in tblog.scalars(r).items():
            expected[name][r["step"]] = value
    assert set(events) == set(expected)
    assert {"protagonist/loss", "adversary/loss", "adversary/steps", "episode/catastrophe", "protagonist/epsilon",
            "adversary/epsilon"} <= set(events)
    for name, series in expected.items():
        assert sorted(events[name]) == sorted(series), name
        np.testing.assert_allclose([events[name][s] for s in sorted(series)],
                                   np.float32([series[s] for s in sorted(series)]), rtol=1e-6, err_msg=name)


def test_a_resumed_log_hides_what_came_after_its_checkpoint(tmp_path, read_scalars):
    def rows(steps, value):
        return [{"seed": 3, "step": s, "chunk": s // 10, "protagonist_loss": value + s} for s in steps]

    with tblog.EventLog(tmp_path) as log:
        log.write(rows((10, 20, 30), 0.0))  # the run is killed after step 30; its checkpoint is at 20
    with tblog.EventLog(tmp_path, purge_step=21) as log:  # the resumed launch, in the same second
        log.write(rows((30, 40), 100.0))
    folder = tblog.seed_folder(tmp_path, 3)
    assert len(list(folder.iterdir())) == 2
    assert read_scalars(folder) == {"protagonist/loss": {10: 10.0, 20: 20.0, 30: 130.0, 40: 140.0}}
