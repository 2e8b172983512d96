"""Shared fixtures. The smoke-scale runs are trained once per session and reused."""

from __future__ import annotations

import struct
from collections import defaultdict
from pathlib import Path

import pytest

from rararl_jax.config import CONFIG_NAMES, REFERENCE_CONFIGS


ROOT = Path(__file__).resolve().parents[1]


def _signal_at_chunk(args, out, sig, chunk: int = 2, timeout: float = 300.0):
    """Start ``python -m rararl_jax.train ARGS --out OUT``, send ``sig`` once it prints chunk ``chunk``;
    returns (exit status, everything it printed)."""
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-u", "-m", "rararl_jax.train", *args, "--out", str(out)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines, deadline = [], time.time() + timeout
    for line in proc.stdout:
        lines.append(line)
        if f"chunk {chunk}/" in line:
            proc.send_signal(sig)
            break
        assert time.time() < deadline, "".join(lines)
    rest = proc.communicate(timeout=timeout)[0]
    return proc.returncode, "".join(lines) + rest


@pytest.fixture
def signal_at_chunk():
    """:func:`_signal_at_chunk`: a training subprocess interrupted by a signal at a chunk."""
    return _signal_at_chunk


@pytest.fixture(scope="session")
def smoke_results(tmp_path_factory):
    """A results folder whose runs/NAME holds every config, and the reference advscripted,
    trained at smoke scale via the CLI (what reproduce trains)."""
    from rararl_jax.cli import train_main

    root = tmp_path_factory.mktemp("results")
    for name in CONFIG_NAMES + REFERENCE_CONFIGS:
        rc = train_main(["--config", name, "--scale", "smoke", "--out", str(root / "runs" / name)])
        assert rc == 0, name
    return root


@pytest.fixture(scope="session")
def smoke_runs(smoke_results):
    return smoke_results / "runs"


def _records(path: Path):
    """The records of a TFRecord file: uint64 length, uint32 crc, data, uint32 crc."""
    data = path.read_bytes()
    i = 0
    while i < len(data):
        (n,) = struct.unpack("<Q", data[i:i + 8])
        yield data[i + 12:i + 12 + n]
        i += 12 + n + 4
    assert i == len(data), f"{path} ends inside a record"


def _read_scalars(folder: Path) -> dict[str, dict[int, float]]:
    """``{tag: {step: value}}`` of a folder's event files as TensorBoard shows them: files in name
    order, and a SessionLog START at step s (a resumed launch) hides the earlier events at s and later."""
    from tensorboardX.proto import event_pb2

    out: dict[str, dict[int, float]] = defaultdict(dict)
    files = sorted(p for p in folder.iterdir() if "tfevents" in p.name)
    assert files, f"no event file in {folder}"
    for path in files:
        for raw in _records(path):
            ev = event_pb2.Event.FromString(raw)
            if ev.HasField("session_log") and ev.session_log.status == event_pb2.SessionLog.START:
                for series in out.values():
                    for step in [s for s in series if s >= ev.step]:
                        del series[step]
            if ev.HasField("summary"):
                for v in ev.summary.value:
                    out[v.tag][ev.step] = v.simple_value
    return dict(out)


@pytest.fixture
def read_scalars():
    """``read_scalars(folder) -> {tag: {step: value}}``: TensorBoard event files read back as TensorBoard shows
    them, with a reader of the tests' own (TFRecord framing, tensorboardX's protobufs)."""
    return _read_scalars
