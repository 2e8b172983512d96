"""SIGTERM is Ctrl-C for training: finish the chunk, save, exit 143; a second signal or the grace time stops at
once; ``--resume`` continues bit for bit."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from rararl_jax.cliutil import EXIT_TERMINATED, exit_status, guard
from rararl_jax.rundir import RunDir, read_metrics
from rararl_jax.signals import Interrupt, Stop

ROOT = Path(__file__).resolve().parents[1]


def test_the_first_signal_asks_for_a_stop_and_a_second_stops_at_once():
    lines: list[str] = []
    with Interrupt(lines.append, grace_s=30) as stop:
        assert stop.requested is None
        stop._handle(signal.SIGTERM, None)
        assert stop.requested == signal.SIGTERM and lines[0].startswith("SIGTERM: finishing this chunk")
        with pytest.raises(Stop) as err:
            stop._handle(signal.SIGINT, None)
        stop.done()
    assert err.value.status == 130 and exit_status(Stop(signal.SIGTERM)) == EXIT_TERMINATED == 143
    assert exit_status(KeyboardInterrupt()) == 130


def test_guard_turns_a_sigterm_into_one_line_and_status_143(capsys):
    def go() -> int:
        signal.raise_signal(signal.SIGTERM)
        return 0

    before = signal.getsignal(signal.SIGTERM)
    assert guard(go, lambda: "stopped here") == 143
    assert capsys.readouterr().err == "stopped here\n"
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_chunk_that_outlasts_the_grace_time_is_abandoned_with_status_143():
    code = ("import os, signal, time; from rararl_jax.signals import Interrupt\n"
            "with Interrupt(print, grace_s=0.3):\n"
            "    os.kill(os.getpid(), signal.SIGTERM); time.sleep(20); print('chunk done')\n")
    t = time.time()
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 143, proc.stderr
    assert "did not finish within 0.3s; stopping at once" in proc.stdout and "chunk done" not in proc.stdout
    assert time.time() - t < 20


@pytest.mark.slow
def test_sigterm_saves_a_checkpoint_exits_143_and_the_run_resumes_bit_for_bit(tmp_path, signal_at_chunk):
    from rararl_jax.cli import train_main

    args = ["--config", "bsdqnadv", "--scale", "smoke", "--set", "train.total_steps=64000"]
    out = tmp_path / "terminated"
    status, text = signal_at_chunk(args, out, signal.SIGTERM)
    assert status == 143, text
    assert "SIGTERM: finishing this chunk" in text and "stopped at chunk" in text and "Traceback" not in text
    done = len(read_metrics(out))
    assert RunDir(out).checkpoint_steps()[-1] == read_metrics(out)[-1]["step"]

    assert train_main(["--resume", "--out", str(out), "--max-chunks", "2"]) == 0
    whole = tmp_path / "whole"
    assert train_main([*args, "--out", str(whole), "--max-chunks", str(done + 2)]) == 0
    resumed, straight = read_metrics(out), read_metrics(whole)
    timing = ("wall_seconds", "steps_per_s")

    def values(rows: list[dict]) -> list[str]:  # as text: a NaN equals a NaN
        return [json.dumps({k: v for k, v in r.items() if k not in timing}, sort_keys=True) for r in rows]

    assert len(resumed) == done + 2 and values(resumed) == values(straight)
    for a, b in zip(jax.tree.leaves(RunDir(out).load_snapshot()), jax.tree.leaves(RunDir(whole).load_snapshot())):
        np.testing.assert_array_equal(a, b)
