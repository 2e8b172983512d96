"""Adding seeds to a reproduction: only the new seeds train (seed numbers and keys continue), the rest is reused."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest

from rararl_jax import reproduce as rp
from rararl_jax import sweep
from rararl_jax.config import ConfigError, load_config
from rararl_jax.rundir import RunDir, RunError

ONLY = ("dqn",)  # the first of names.CONFIG_ORDER: evaluate_all skips configs without runs


class Killed(Exception):
    """Stands for SIGKILL: raised from the log, it leaves whatever was on disk at that line."""


def _kill_at(match: str, lines: list):
    def log(line: str) -> None:
        lines.append(line)
        if match in line:
            raise Killed(line)

    return log


def _listing(folder: Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in sorted(folder.rglob("*")) if p.is_file()}


def _train(out: Path, seeds: int, log=lambda line: None, **kw) -> bool:
    return rp.train_all("smoke", seeds, out, configs=ONLY, log=log, **kw)


def _evaluate(out: Path, log) -> list[dict]:
    """evaluate_all without an adversary (conditions none and random: fewer programs to compile)."""
    return rp.evaluate_all(out / "runs", {"adversarial": None}, out / "eval", log=log)


@pytest.fixture(scope="module")
def continued(tmp_path_factory):
    """A 2-seed dqn folder (evaluated), continued to 3 seeds through a kill and a resume, then evaluated again."""
    out = tmp_path_factory.mktemp("continued")
    keys: list[tuple] = []
    with pytest.MonkeyPatch.context() as mp:  # which seed keys each run asks for
        seed_keys = sweep.seed_keys
        mp.setattr(sweep, "seed_keys", lambda *a: keys.append(a) or seed_keys(*a))
        assert _train(out, 2)
        before_eval = _evaluate(out, log=lambda line: None)
        base = _listing(out / "runs" / "dqn")
        cache = _listing(out / "eval" / "dqn")
        killed: list[str] = []
        with pytest.raises(Killed):  # the new run is killed after its first checkpoint
            _train(out, 3, log=_kill_at("[dqn] chunk 2/", killed))
        resumed: list[str] = []
        assert _train(out, 3, log=resumed.append)
    evaluated: list[str] = []
    rows = _evaluate(out, log=evaluated.append)
    return {"out": out, "base": base, "cache": cache, "killed": killed, "resumed": resumed, "keys": keys,
            "evaluated": evaluated, "rows": rows, "before_eval": before_eval}


def test_more_seeds_train_only_the_new_ones_in_a_sibling_run(continued):
    out, runs = continued["out"], continued["out"] / "runs"
    assert _listing(runs / "dqn") == continued["base"]  # seeds 0-1: not a file touched
    assert any(line.startswith(f"[dqn] already trained in {runs / 'dqn'}") for line in continued["killed"])
    assert any("1 seed (2)" in line and str(runs / "dqn+seed2") in line for line in continued["killed"])
    extra = RunDir(runs / "dqn+seed2")
    assert extra.is_complete() and [r.path for r in rp.seed_runs(runs, "dqn")] == [runs / "dqn", extra.path]
    info = extra.info()
    assert (info["num_seeds"], info["first_seed"], info["seeds"]) == (1, 2, [2])
    assert {r["seed"] for r in extra.read_metrics()} == {2}
    assert all(np.asarray(x).shape[0] == 1 for x in jax.tree.leaves(extra.load_snapshot()))
    # The interrupted extra run resumed from its checkpoint, like any other.
    assert any(line.startswith(f"resumed {extra.path} at chunk 1") for line in continued["resumed"])
    assert f"[dqn] already trained in {runs / 'dqn'}" in continued["resumed"]
    assert _train(out, 3)  # all there: nothing trains
    assert _listing(runs / "dqn") == continued["base"]


def test_the_new_seed_has_the_key_of_seed_2_of_one_3_seed_sweep(continued):
    """Seed i's key is fold_in(key(config.seed), i) whatever the sweep's size; the new run starts at index 2.

    (Its training is not bit-identical to seed 2 of a fresh 3-seed sweep on CPU: a vmapped batch of 1
    and one of 3 round some float32 sums differently, by about 1 ulp.)
    """
    np.testing.assert_array_equal(jax.random.key_data(sweep.seed_keys(0, 1, 2)),
                                  jax.random.key_data(sweep.seed_keys(0, 3))[2:])
    np.testing.assert_array_equal(jax.random.key_data(sweep.seed_keys(7, 3, 5)),
                                  jax.random.key_data(sweep.seed_keys(7, 8))[5:])
    assert load_config("dqn", "smoke").seed == 0
    assert continued["keys"] == [(0, 2, 0), (0, 1, 2), (0, 1, 2)]  # base; the new run, then its resume


def test_evaluation_covers_every_seed_and_reuses_the_finished_ones(continued):
    rows, out = continued["rows"], continued["out"]
    assert {r["seed"] for r in rows if r["config"] == "dqn"} == {0, 1, 2}
    for key in {(r["step"], r["condition"]) for r in rows if r["config"] == "dqn"}:
        assert sorted(r["seed"] for r in rows if r["config"] == "dqn" and (r["step"], r["condition"]) == key) \
            == [0, 1, 2]
    old = [r for r in rows if r["config"] == "dqn" and r["seed"] < 2]
    assert old == [r for r in continued["before_eval"] if r["config"] == "dqn"]
    # Only the new run's snapshots were evaluated; the cache of seeds 0-1 is untouched.
    assert continued["evaluated"] and all(line.startswith("[dqn] evaluated snapshot")
                                          for line in continued["evaluated"])
    assert len(continued["evaluated"]) == len(RunDir(out / "runs" / "dqn").snapshot_list())
    assert _listing(out / "eval" / "dqn") == continued["cache"]
    assert sorted(p.name for p in (out / "eval" / "dqn+seed2").glob("*.json")) \
        == sorted(p.name for p in (out / "eval" / "dqn").glob("*.json"))


def test_fewer_seeds_or_another_config_are_refused_and_change_nothing(continued):
    runs = continued["out"] / "runs"
    kept = _listing(runs)
    with pytest.raises(RunError, match=r"holds 3 seeds of dqn .* more than the 2 of this reproduction; "
                                       r"pass --seeds 3"):
        _train(continued["out"], 2)
    with pytest.raises(RunError, match=r"runs/dqn holds a dqn run at scale smoke, not this reproduction's config"):
        _train(continued["out"], 4, overrides=["train.batch_size=4"])
    with pytest.raises(ConfigError, match="--seeds must be >= 1"):
        _train(continued["out"], 0)
    assert _listing(runs) == kept


def test_seeds_to_add_must_shard_over_the_cpu_devices(continued):
    runs, config = continued["out"] / "runs", load_config("dqn", "smoke")
    with pytest.raises(ConfigError, match=r"--cpu-devices 2 shards the seeds: the 1 seed\(s\) that --seeds 4 adds "
                                          r"to the 3 of dqn in .* must be a multiple of 2 \(e\.g\. --seeds 5\)"):
        _train(continued["out"], 4, cpu_devices=2)
    parts, stale = rp.plan_seeds(runs, "dqn", config, 5, cpu_devices=2)
    assert [(p.run.path.name, p.first, p.count) for p in parts] == [("dqn", 0, 2), ("dqn+seed2", 2, 1),
                                                                    ("dqn+seeds3-4", 3, 2)]
    assert not stale and not (runs / "dqn+seeds3-4").exists()
    with pytest.raises(ConfigError, match=r"--seeds must be a multiple of 2 \(got 3\)"):
        rp.plan_seeds(runs.parent / "empty", "dqn", config, 3, cpu_devices=2)


def test_a_gap_in_the_seeds_or_a_misnamed_run_is_refused(continued, tmp_path):
    runs, config = tmp_path / "runs", load_config("dqn", "smoke")
    shutil.copytree(continued["out"] / "runs" / "dqn", runs / "dqn")
    shutil.copytree(continued["out"] / "runs" / "dqn+seed2", runs / "dqn+seed4")
    with pytest.raises(RunError, match=r"dqn\+seed4 is named for seed 4 of dqn, but its run.json holds 1 seed\(s\) "
                                       r"from index 2"):
        rp.plan_seeds(runs, "dqn", config, 5)
    info = json.loads((runs / "dqn+seed4" / "run.json").read_text())
    (runs / "dqn+seed4" / "run.json").write_text(json.dumps({**info, "first_seed": 4, "seeds": [4]}))
    with pytest.raises(RunError, match=r"dqn\+seed4 holds seed 4 of dqn, but .* holds no run of its seeds 2-3"):
        rp.plan_seeds(runs, "dqn", config, 5)
    # A folder killed before its first checkpoint holds nothing to resume: it is trained again.
    shutil.rmtree(runs / "dqn+seed4" / "checkpoints")
    parts, stale = rp.plan_seeds(runs, "dqn", config, 5)
    assert [(p.run.path.name, p.first, p.count) for p in parts] == [("dqn", 0, 2), ("dqn+seeds2-4", 2, 3)]
    assert [p.run.path.name for p in stale] == ["dqn+seed4"]


def test_the_risk_analysis_scores_the_seeds_of_every_run_of_a_config(continued):
    from rararl_jax import risk

    runs = continued["out"] / "runs"
    analysis = risk.analyse(runs, episodes=2, max_steps=40, horizons=(10,), configs=ONLY, log=lambda line: None,
                            runs_of=rp.seed_runs)
    assert analysis.seeds == {"dqn": [0, 1, 2]}  # dqn (seeds 0-1) and dqn+seed2
    cells = analysis.baselines + analysis.results
    assert cells and all(sorted(cell.per_seed) == [0, 1, 2] for cell in cells)
    assert {(c.agent, c.condition) for c in cells} == {(a, c) for a in ("protagonist", risk.BASELINE_AGENT)
                                                       for c in ("none", "random")}
    alone = risk.analyse(runs, episodes=2, max_steps=40, horizons=(10,), configs=ONLY, log=lambda line: None)
    assert alone.seeds == {"dqn": [0, 1]}  # without runs_of: runs/NAME only
    pairs = {(c.agent, c.condition): c.per_seed for c in alone.baselines}
    for cell in analysis.baselines:  # the base run's seeds score the same either way
        assert {s: cell.per_seed[s] for s in (0, 1)} == pytest.approx(pairs[cell.agent, cell.condition], nan_ok=True)
