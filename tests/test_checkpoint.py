"""Checkpoints: round trip, checksums that catch data changed in place, fallback to the previous one."""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import pytest

from rararl_jax import checkpoint as ckpt

ROOT = Path(__file__).resolve().parents[1]


def _state(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    return {
        "params": {"kernel": jnp.asarray(rng.standard_normal((64, 256)), jnp.float32),
                   "bias": jnp.asarray(rng.standard_normal(256), jnp.float32)},
        "frames": jnp.asarray(rng.integers(0, 256, (32, 84, 84, 3)), jnp.uint8),  # replay-like, ~680 KB
        "done": jnp.asarray(rng.integers(0, 2, 32).astype(bool)),
        "step": jnp.asarray(seed, jnp.int32),
        "key": jax.random.key(seed),
    }


def _assert_equal(a, b):
    a, b = ckpt.to_storable(a), ckpt.to_storable(b)
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        assert np.asarray(x).dtype == np.asarray(y).dtype
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _overwrite_in_place(step_dir: Path, n: int = 2000) -> Path:
    """Change ``n`` bytes in the middle of the checkpoint's largest array data file; size unchanged."""
    files = [p for p in (step_dir / "state").rglob("*") if p.is_file() and p.parent.name == "d"]
    victim = max(files, key=lambda p: p.stat().st_size)
    size = victim.stat().st_size
    n = min(n, size // 2)
    with open(victim, "r+b") as f:
        f.seek(size // 2 - n // 2)
        old = f.read(n)
        f.seek(size // 2 - n // 2)
        f.write(bytes(255 - b for b in old))
    assert victim.stat().st_size == size
    return victim


@pytest.fixture
def two_checkpoints(tmp_path):
    c = ckpt.Checkpointer(tmp_path / "ck", keep=2)
    c.save(10, _state(10), {"chunk": 1, "step": 10})
    c.save(20, _state(20), {"chunk": 2, "step": 20})
    return c, tmp_path / "ck"


def test_round_trip_with_checksums(two_checkpoints):
    c, root = two_checkpoints
    assert c.all_steps() == [10, 20] and c.latest_step() == 20
    state, meta = c.restore(_state(0))
    _assert_equal(state, _state(20))
    assert meta == {"chunk": 2, "step": 20}
    assert jnp.issubdtype(state["key"].dtype, jax.dtypes.prng_key)
    state, meta = c.restore(_state(0), step=10)
    _assert_equal(state, _state(10))
    assert (root / "20" / "checksums").is_dir()
    c.close()


def test_checksums_are_independent_of_the_container_and_see_one_changed_byte():
    s = ckpt.to_storable(_state(3))
    sums = ckpt.checksums(s)
    assert sums == ckpt.checksums(jax.tree.map(np.asarray, s))
    assert set(sums) == {jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(s)[0]}
    frames = np.array(s["frames"])
    frames[5, 7, 1] ^= 1
    changed = ckpt.checksums({**s, "frames": frames})
    assert [k for k in sums if sums[k] != changed[k]] == ["['frames']"]
    # dtype and shape are part of the checksum, not just the bytes
    assert ckpt.checksums(np.zeros(4, np.int32)) != ckpt.checksums(np.zeros(4, np.float32))
    assert ckpt.checksums(np.zeros((2, 2), np.int32)) != ckpt.checksums(np.zeros(4, np.int32))


def test_data_overwritten_in_place_is_detected(two_checkpoints):
    c, root = two_checkpoints
    _overwrite_in_place(root / "20")
    # orbax alone reads the changed file without complaint and returns other values
    # (the frames are stored uncompressed); only the checksums catch it.
    manager = ocp.CheckpointManager(root)
    plain = manager.restore(20, args=ocp.args.Composite(state=ocp.args.StandardRestore()))["state"]
    manager.close()
    assert not np.array_equal(np.asarray(plain["frames"]), np.asarray(_state(20)["frames"]))
    with pytest.raises(ckpt.CheckpointError,
                       match=r"checkpoint 20 in .* is corrupt \(checksum mismatch in \['frames'\]") as err:
        c.restore(_state(0), step=20)
    assert "\n" not in str(err.value)
    c.close()


def test_corrupt_latest_falls_back_to_the_previous_with_a_warning(two_checkpoints):
    c, root = two_checkpoints
    _overwrite_in_place(root / "20")
    warnings = []
    state, meta = c.restore(_state(0), warn=warnings.append)
    _assert_equal(state, _state(10))
    assert meta["step"] == 10
    assert len(warnings) == 1 and "\n" not in warnings[0]
    assert "checkpoint 20" in warnings[0] and "corrupt" in warnings[0]
    assert "20.corrupt" in warnings[0] and "restored checkpoint 10" in warnings[0]
    # moved aside, kept for inspection; the run can write step 20 again
    assert (root / "20.corrupt").is_dir() and not (root / "20").exists()
    assert c.latest_step() == 10
    c.save(20, _state(21), {"chunk": 2, "step": 20})
    _assert_equal(c.restore(_state(0))[0], _state(21))
    c.close()


def test_default_warning_is_one_stderr_line(two_checkpoints, capsys):
    c, root = two_checkpoints
    _overwrite_in_place(root / "20")
    c.restore(_state(0))
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning: checkpoint 20 ")
    c.close()


def test_every_checkpoint_corrupt_is_one_error(two_checkpoints):
    c, root = two_checkpoints
    _overwrite_in_place(root / "20")
    _overwrite_in_place(root / "10")
    with pytest.raises(ckpt.CheckpointError, match=r"every checkpoint in .* is unusable \(20: corrupt \(checksum.*; 10: corrupt \(checksum") as err:
        c.restore(_state(0))
    assert "\n" not in str(err.value)
    assert (root / "20").is_dir() and (root / "10").is_dir()  # nothing moved when nothing restores
    c.close()


def test_single_corrupt_checkpoint_says_there_is_nothing_to_fall_back_to(tmp_path):
    c = ckpt.Checkpointer(tmp_path / "ck", keep=2)
    c.save(10, _state(10), {"step": 10})
    _overwrite_in_place(tmp_path / "ck" / "10")
    with pytest.raises(ckpt.CheckpointError, match=r"checkpoint 10 in .* is corrupt .*no earlier checkpoint"):
        c.restore(_state(0))
    c.close()
    with pytest.raises(ckpt.CheckpointError, match="no checkpoint in"):
        ckpt.Checkpointer(tmp_path / "empty").restore(_state(0))


def test_checkpoint_without_checksums_restores_unverified(tmp_path):
    # Written as before checksums existed: state and meta items only.
    manager = ocp.CheckpointManager((tmp_path / "ck").resolve(), options=ocp.CheckpointManagerOptions(create=True))
    manager.save(5, args=ocp.args.Composite(state=ocp.args.StandardSave(ckpt.to_storable(_state(5))),
                                            meta=ocp.args.JsonSave({"step": 5})))
    manager.wait_until_finished()
    manager.close()
    state, meta = ckpt.Checkpointer(tmp_path / "ck").restore(_state(0))
    _assert_equal(state, _state(5))
    assert meta == {"step": 5}


def test_snapshot_checksums(tmp_path):
    rng = np.random.default_rng(0)
    params = {"protagonist": {"w": rng.standard_normal((30, 100)).astype(np.float32),
                              "table": rng.integers(0, 256, (400, 1000)).astype(np.uint8)}}
    path = ckpt.save_snapshot(tmp_path / "snaps", 40, params)
    assert (path / "checksums.json").is_file()
    assert [s for s, _ in ckpt.list_snapshots(tmp_path / "snaps")] == [40]
    loaded = ckpt.load_snapshot(path)["protagonist"]
    for k in params["protagonist"]:
        np.testing.assert_array_equal(np.asarray(loaded[k]), params["protagonist"][k])
    files = [p for p in path.rglob("*") if p.is_file() and p.parent.name == "d"]
    victim = max(files, key=lambda p: p.stat().st_size)
    data = bytearray(victim.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 2000] = bytes(255 - b for b in data[mid:mid + 2000])
    victim.write_bytes(bytes(data))
    with pytest.raises(ckpt.CheckpointError, match=r"snapshot .* is corrupt \(checksum mismatch in \['protagonist'\]\['table'\]"):
        ckpt.load_snapshot(path)


def _cli(args):
    return subprocess.run([sys.executable, "-m", "rararl_jax.train", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_resume_after_a_checkpoint_overwritten_in_place(smoke_runs, tmp_path):
    # The failure: a data file changed in place (same size) resumed with exit 0
    # and wrong weights. Now --resume warns, moves it aside and resumes from the one before.
    import shutil

    run = tmp_path / "run"
    shutil.copytree(smoke_runs / "dqn", run)
    steps = sorted(int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit())
    assert len(steps) == 2
    _overwrite_in_place(run / "checkpoints" / str(steps[-1]))
    proc = _cli(["--resume", "--out", str(run)])
    assert proc.returncode == 0, proc.stderr
    warnings = [ln for ln in proc.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1 and f"checkpoint {steps[-1]}" in warnings[0], proc.stderr
    assert f"restored checkpoint {steps[0]}" in warnings[0]
    assert (run / "checkpoints" / f"{steps[-1]}.corrupt").is_dir()
    # the chunk after steps[0] was trained again and saved as steps[-1]
    assert sorted(int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit()) == steps


def test_orbax_cadence_advice_is_filtered_and_real_errors_still_show(tmp_path, monkeypatch, caplog):
    """orbax's 'Waiting for previous save ... checkpointing less frequently' never reaches a handler;
    without the filter it would (threshold lowered so every save triggers it); other records pass."""
    from absl import logging as absl_logging
    from orbax.checkpoint import checkpoint_manager

    monkeypatch.setattr(checkpoint_manager, "_WAIT_FOR_PREV_SAVE_WARNING_THRESHOLD_SECS", -1.0)
    caplog.set_level(logging.INFO)
    small = {"w": jnp.arange(8, dtype=jnp.float32)}

    def cadence_records():
        return [r for r in caplog.records if "Waiting for previous save" in r.getMessage()]

    c = ckpt.Checkpointer(tmp_path / "ck", keep=2)
    for step in (1, 2, 3):
        c.save(step, small, {"step": step})
    assert not cadence_records()
    absl_logger = logging.getLogger("absl")
    filters = [f for f in absl_logger.filters if isinstance(f, ckpt.CadenceFilter)]
    assert len(filters) == 1  # installed once, however many checkpointers
    for f in filters:
        monkeypatch.setattr(absl_logger, "filters", [g for g in absl_logger.filters if g is not f])
    c.save(4, small, {"step": 4})
    assert cadence_records(), "the lowered threshold should make orbax give its advice"
    c.close()
    caplog.clear()
    ckpt.quiet_cadence_warnings()
    absl_logging.warning("Waiting for previous save to complete took %f seconds. If this number is high, "
                         "consider checkpointing less frequently.", 1.3)
    absl_logging.error("checkpoint write failed: No space left on device")
    messages = [r.getMessage() for r in caplog.records]
    assert messages == ["checkpoint write failed: No space left on device"]
