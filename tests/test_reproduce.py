"""The reproduction pipeline at smoke scale: every file, and resuming a killed reproduction."""

from __future__ import annotations

import csv
import itertools
import json
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest

from rararl_jax import evaluate as ev
from rararl_jax import reproduce as rp
from rararl_jax.cli import reproduce_main
from rararl_jax.names import CONDITION_ORDER, CONFIG_ORDER, REFERENCE_ROW
from rararl_jax.rundir import RunDir

RETRAINED = ("bsdqnadv", "bsdqnadvriskaverse")


class Killed(Exception):
    """Stands for SIGKILL: raised from the log, it leaves whatever was on disk at that line."""


def _kill_at(match: str, count: int = 1, lines: list | None = None):
    seen = []

    def log(line: str) -> None:
        if lines is not None:
            lines.append(line)
        if match in line:
            seen.append(line)
            if len(seen) == count:
                raise Killed(line)

    return log


def _listing(folder: Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_a_killed_reproduction_resumes_where_it_stopped(smoke_results, tmp_path):
    out = tmp_path / "r"
    shutil.copytree(smoke_results / "runs", out / "runs")
    for name in RETRAINED:
        shutil.rmtree(out / "runs" / name)
    kept = _listing(out / "runs" / "dqn")

    # 1. Killed while training the second of two missing configs, after its first checkpoint.
    with pytest.raises(Killed):
        rp.reproduce("smoke", 1, out, log=_kill_at("[bsdqnadvriskaverse] chunk 2/"))
    assert RunDir(out / "runs" / "bsdqnadv").is_complete()
    partial = RunDir(out / "runs" / "bsdqnadvriskaverse")
    assert partial.has_checkpoints() and not partial.is_complete()
    adv_done = _listing(out / "runs" / "bsdqnadv")

    # 2. Resumed: finished runs are not retrained, the partial one resumes; killed again in evaluation.
    lines: list[str] = []
    with pytest.raises(Killed):
        rp.reproduce("smoke", 1, out, log=_kill_at("evaluated snapshot", 3, lines))
    assert "[bsdqnadv] already trained" in "\n".join(lines)
    assert any(line.startswith(f"resumed {partial.path} at chunk 1") for line in lines)
    assert partial.is_complete()
    assert _listing(out / "runs" / "dqn") == kept and _listing(out / "runs" / "bsdqnadv") == adv_done
    cache = out / "eval" / "main" / "dqn"
    cached = _listing(cache)
    assert len(cached) == 2  # the third snapshot was being evaluated when it was killed

    # The resumed run is the uninterrupted one, bit for bit.
    resumed, whole = partial.load_snapshot(), RunDir(smoke_results / "runs" / "bsdqnadvriskaverse").load_snapshot()
    for a, b in zip(jax.tree.leaves(resumed), jax.tree.leaves(whole)):
        np.testing.assert_array_equal(a, b)

    # 3. Resumed evaluation: the saved snapshots are not evaluated again; the report is written.
    lines = []
    index = rp.reproduce("smoke", 1, out, log=lines.append)
    assert index == out / "index.md"
    assert not any(line.startswith("[dqn] evaluated") and "step 160" in line for line in lines), lines
    assert any(line.startswith("[dqn] evaluated") and "step 480" in line for line in lines)
    assert {k: v for k, v in _listing(cache).items() if k in cached} == cached
    rows = (out / "curves.jsonl").read_text()

    # 4. The same numbers as a reproduction that evaluates everything at once.
    shutil.rmtree(out / "eval")
    rp.reproduce("smoke", 1, out, log=lambda line: None)
    assert (out / "curves.jsonl").read_text() == rows

    meta = json.loads((out / "meta.json").read_text())
    assert {"seeds", "total_steps", "xi", "episodes", "max_steps", "wall_time_s"} <= set(meta)
    assert (meta["seeds"], meta["total_steps"], meta["xi"], meta["max_steps"]) == (1, 480, 160, 60)
    assert set(meta["train_wall_s"]) == set(RETRAINED)  # the runs this folder trained, over both invocations
    assert meta["wall_time_s"] >= sum(json.loads((out / "wall.json").read_text()).values()) - 60
    assert meta["reference_attacker"] in ("advscripted", "stand-in: bsdqnadv")


@pytest.mark.slow
def test_reproduce_writes_every_file(smoke_results):
    assert reproduce_main(["--scale", "smoke", "--seeds", "1", "--out", str(smoke_results)]) == 0
    names = ["table1.md", "table1.csv", "table_powered.md", "table_powered.csv", "td_credit.png",
             "filmstrip.png", "curves.jsonl", "results.json", "index.md", "meta.json"]
    names += [f"curves_{c}.png" for c in CONDITION_ORDER]
    for name in names:
        assert (smoke_results / name).stat().st_size > 0, name
    with open(smoke_results / "table1.csv") as f:
        table = list(csv.DictReader(f))
    assert {r["config"] for r in table} == set(CONFIG_ORDER) | {REFERENCE_ROW}
    assert {r["condition"] for r in table} == set(CONDITION_ORDER)
    powered = (smoke_results / "table_powered.md").read_text()
    assert "| *scripted driver* |" in powered and "### Adv. vs scripted" in powered
    assert "final bsdqnadvriskaverse adversary" in (smoke_results / "table1.md").read_text()
    index = (smoke_results / "index.md").read_text()
    for part in ("curves_none.png", "filmstrip.png", "## Claims", "Table 1, powered", "commit:", "readings.md"):
        assert part in index, part
    both = (smoke_results / "readings.md").read_text()  # the risk configs under both test-time readings
    for config in ("bsdqnrandriskaverse", "bsdqnadvriskaverse"):
        for cond in ("none", "random", "adversarial", "wall_seeker"):
            assert f"| {config} | {cond} |" in both, (config, cond)
    if not rp.reference_available("smoke"):
        assert "STAND-IN" in powered and "STAND-IN" in index
    rows = [json.loads(line) for line in (smoke_results / "curves.jsonl").read_text().splitlines()]
    assert len(rows) == 6 * 3 * len(CONDITION_ORDER) + len(CONDITION_ORDER)  # 3 snapshots, 1 seed
    assert all(0.0 <= r["crashed"] <= 1.0 for r in rows)
    assert all(r["td_a"] != 0.0 for r in rows if r["condition"] == "adversarial" and r["config"] in rp.ADV_CONFIGS)



@pytest.mark.slow
def test_meta_records_the_commit_the_reproduction_started_from(smoke_results, monkeypatch):
    """A long reproduction outlives commits: meta.json names the checkout it ran, and notes a move."""
    from rararl_jax import provenance

    heads = itertools.chain(["aaaa"], itertools.repeat("bbbb"))
    monkeypatch.setattr(rp, "commit", lambda: next(heads))  # where reproduce reads the commit it starts from
    monkeypatch.setattr(provenance, "commit", lambda: next(heads))  # where provenance.moved looks again
    rp.reproduce("smoke", 1, smoke_results, log=lambda line: None)
    meta = json.loads((smoke_results / "meta.json").read_text())
    assert meta["commit"] == "aaaa"
    assert "the checkout moved to bbbb while this reproduction ran" in meta["notes"]


def test_a_reproduction_folder_of_another_scale_is_refused(smoke_results, tmp_path):
    """(More seeds than a folder holds are added to it, not refused: tests/test_reproduce_seeds.py.)"""
    out = tmp_path / "r"
    shutil.copytree(smoke_results / "runs" / "dqn", out / "runs" / "dqn")
    assert reproduce_main(["--scale", "cpu", "--seeds", "1", "--out", str(out)]) == 2
    assert reproduce_main(["--scale", "smoke", "--seeds", "2", "--out", str(out), "--set", "train.batch_size=4"]) == 2
    assert _listing(out / "runs" / "dqn") == _listing(smoke_results / "runs" / "dqn")


@pytest.mark.parametrize("every", ["0", "-1"])
def test_a_stress_every_below_one_is_refused_before_anything_runs(tmp_path, capsys, every):
    out = tmp_path / "r"
    assert reproduce_main(["--scale", "smoke", "--seeds", "1", "--out", str(out), "--stress-every", every]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: --stress-every must be a positive"), lines
    assert not out.exists()


def test_evaluation_cache_is_reused_only_with_the_same_settings(smoke_runs, tmp_path):
    run = smoke_runs / "bsdqn"
    lines: list[str] = []
    first = ev.evaluate_run(run, "wall_seeker", cache=tmp_path, log=lines.append)
    assert len(lines) == 3 and len(list(tmp_path.glob("*.json"))) == 3
    lines.clear()
    assert ev.evaluate_run(run, "wall_seeker", cache=tmp_path, log=lines.append) == first and not lines
    (tmp_path / "480.json").write_text('{"spec": {"cut": ')  # a file a kill cut short
    again = ev.evaluate_run(run, "wall_seeker", cache=tmp_path, log=lines.append)
    assert again == first and len(lines) == 1
    lines.clear()
    other = ev.evaluate_run(run, "wall_seeker", cache=tmp_path, perturb_every=2, log=lines.append)
    assert len(lines) == 3 and other != first


def test_the_advscripted_attacker_comes_from_its_run_directory(smoke_runs, tmp_path):
    """Until the advscripted config exists, a bsdqnadv smoke run stands in for its run directory."""
    runs = tmp_path / "runs"
    for name in (rp.ADV_SOURCE, rp.STAND_IN):
        shutil.copytree(smoke_runs / name, runs / name)
    shutil.copytree(smoke_runs / "bsdqnadv", runs / rp.REFERENCE_ATTACKER)
    perturbers, described, notes = rp.attackers(runs, available=True)
    assert str((runs / rp.REFERENCE_ATTACKER).resolve()) in perturbers["advscripted"].source
    assert not notes and "STAND-IN" not in described["advscripted"]
    assert perturbers["wall_seeker"] == "wall_seeker" and rp.ADV_SOURCE in perturbers["adversarial"].source
    stand_in, described, notes = rp.attackers(runs, available=False)
    assert str((runs / rp.STAND_IN).resolve()) in stand_in["advscripted"].source
    assert notes and described["advscripted"].startswith("STAND-IN")
