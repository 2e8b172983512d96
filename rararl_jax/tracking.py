"""Weights & Biases beside metrics.jsonl and TensorBoard (``--wandb PROJECT``): one wandb run per seed.

Every chunk's metrics rows reach a :class:`WandbLog` through the runner's row
sinks (:func:`rararl_jax.runner.row_sinks`); each row is logged with the
TensorBoard tags (:func:`rararl_jax.tblog.scalars`) at its env step. Each seed of
a run directory is one wandb run: its id is kept in ``RUN/wandb.json``, so a
resumed run (Ctrl-C, SIGTERM, a requeued job) continues the same wandb run
(``resume="allow"``); the rows after its checkpoint that an earlier launch had
logged come again, with the same values (training resumes bit for bit), and
wandb keeps the first. Runs are grouped by reproduction (``reproduce``: the
results folder's name) or by run directory (``train``), typed by config, and
carry the resolved config. At the end: ``training.png`` into each seed's run, and
the results figures (and results.json as its summary) into one ``report`` run.

``--wandb-mode offline`` writes ``RUN/wandb/offline-run-*`` folders (sync them with
``wandb sync``; every launch of a resumed run writes one more, with the same id);
:func:`read_offline` reads one back. Needs the cluster extra (``pip install
'rararl_jax[cluster]'``); the core never imports this module.
"""

from __future__ import annotations

import dataclasses
import json
import re
import secrets
import struct
from pathlib import Path
from typing import Any, Iterable, Mapping

from rararl_jax import tblog
from rararl_jax.config import Config
from rararl_jax.rundir import RunDir

STATE_FILE = "wandb.json"
FIGURES = ("curves_*.png", "td_credit.png", "filmstrip.png", "risk_*.png")
"""The results figures a reproduction's report run gets."""


def _wandb() -> Any:
    try:
        import wandb
    except ImportError as err:  # a one-line error, not a traceback
        raise FileNotFoundError("--wandb needs the wandb package: pip install 'rararl_jax[cluster]'") from err
    return wandb


def reproduction_group(out: str | Path) -> str:
    """The wandb group of a reproduction: its results folder's name (``results/smoke`` -> ``smoke``)."""
    return Path(out).resolve().name


def _state(folder: Path) -> dict[str, Any]:
    path = folder / STATE_FILE
    return json.loads(path.read_text()) if path.exists() else {"runs": {}, "figures": []}


def _save_state(folder: Path, state: Mapping[str, Any]) -> None:
    tmp = folder / f".{STATE_FILE}.tmp"
    tmp.write_text(json.dumps(state, indent=1))
    tmp.replace(folder / STATE_FILE)


def _new_id(label: str) -> str:
    return f"{re.sub(r'[^A-Za-z0-9_-]', '-', label)[:48]}-{secrets.token_hex(4)}"


@dataclasses.dataclass
class Tracking:
    """What ``--wandb`` asks for: the project, wandb's mode (None: wandb's default) and a group (None: per run)."""

    project: str
    mode: str | None = None
    group: str | None = None

    def init(self, folder: Path, key: str, label: str, **kwargs: Any) -> Any:
        """The wandb run ``key`` of ``folder`` (its id kept in ``folder/wandb.json``): created, or resumed."""
        wandb = _wandb()
        state = _state(folder)
        run_id = state["runs"].get(key)
        if run_id is None:
            run_id = state["runs"][key] = _new_id(label)
            _save_state(folder, state)
        settings = wandb.Settings(console="off", silent=True)
        return wandb.init(project=self.project, id=run_id, resume="allow", name=label, dir=str(folder),
                          mode=self.mode, reinit="create_new", settings=settings, **kwargs)

    def _seed_run(self, run_dir: RunDir, config: Config, seed: int) -> Any:
        group = self.group or run_dir.path.name
        return self.init(run_dir.path, str(seed), f"{run_dir.path.name}-seed{seed}", group=group,
                         job_type=config.name, tags=[config.name, config.scale],
                         config={**dataclasses.asdict(config), "seed": seed, "run_dir": str(run_dir.path.resolve())})

    def sinks(self, config: Config, run_dir: RunDir, purge: int | None = None) -> list[WandbLog]:
        """The runner's row sink for one run (:func:`rararl_jax.runner.row_sinks` takes this method)."""
        return [WandbLog(self, run_dir, config)]

    def log_training_figure(self, run_dir: str | Path) -> None:
        """``training.png`` into each seed's wandb run of ``run_dir`` (once per seed: wandb.json remembers)."""
        run = RunDir(run_dir)
        figure = run.path / "training.png"
        state = _state(run.path)
        if not figure.exists() or not state["runs"]:
            return
        wandb, config = _wandb(), run.config()
        for key in sorted(set(state["runs"]) - set(state["figures"]), key=int):
            wb = self._seed_run(run, config, int(key))
            wb.log({"training": wandb.Image(str(figure))})
            wb.finish()
            state = _state(run.path)
            state["figures"] = sorted(set(state["figures"]) | {key}, key=int)
            _save_state(run.path, state)

    def log_reproduction(self, out: str | Path) -> None:
        """At the end of a reproduction: every run's training.png, then the results figures and results.json
        (as the summary) into the reproduction's ``report`` run."""
        out = Path(out)
        for path in sorted((out / "runs").iterdir()) if (out / "runs").is_dir() else ():
            if RunDir(path).is_run():
                self.log_training_figure(path)
        wandb = _wandb()
        group = self.group or reproduction_group(out)
        wb = self.init(out, "report", f"{group}-report", group=group, job_type="report")
        images = {p.stem: wandb.Image(str(p)) for pattern in FIGURES for p in sorted(out.glob(pattern))}
        if images:
            wb.log(images)
        if (out / "results.json").exists():
            wb.summary.update({"results": json.loads((out / "results.json").read_text())})
        wb.finish()


class WandbLog:
    """A row sink: each row's :func:`rararl_jax.tblog.scalars` logged at its ``step`` to its seed's wandb run."""

    def __init__(self, tracking: Tracking, run_dir: RunDir, config: Config):
        self.tracking, self.run_dir, self.config = tracking, run_dir, config
        self._runs: dict[int, Any] = {}

    def write(self, rows: Iterable[Mapping[str, Any]]) -> None:
        for row in rows:
            seed = int(row["seed"])
            if seed not in self._runs:
                self._runs[seed] = self.tracking._seed_run(self.run_dir, self.config, seed)
            self._runs[seed].log(tblog.scalars(row), step=int(row["step"]))

    def close(self) -> None:
        for run in self._runs.values():
            run.finish()
        self._runs.clear()


def _records(path: Path) -> Iterable[bytes]:
    """The records of a ``.wandb`` file: a 7-byte header, then LevelDB's log format (32 KiB blocks of
    records with a 7-byte header: crc, length, type full / first / middle / last)."""
    data, i, block, parts = path.read_bytes(), 7, 32768, b""
    if data[:4] != b":W&B":
        raise ValueError(f"{path} is not a wandb run file")
    while i + 7 <= len(data):
        if block - i % block < 7:  # a block's trailer
            i += block - i % block
            continue
        _, n, kind = struct.unpack("<IHB", data[i:i + 7])
        chunk, i = data[i + 7:i + 7 + n], i + 7 + n
        if kind == 1:
            yield chunk
        elif kind == 2:
            parts = chunk
        elif kind == 3:
            parts += chunk
        elif kind == 4:
            yield parts + chunk
            parts = b""


def read_offline(folder: str | Path) -> dict[str, Any]:
    """What an offline run folder (``offline-run-*``) holds: ``{"id", "group", "job_type", "config", "history"}``,
    ``history`` the logged rows (``_step`` is the env step; an image is a dict with ``_type: image-file``),
    without wandb's own keys (``_timestamp``, ...)."""
    from wandb.proto import wandb_internal_pb2 as pb

    files = list(Path(folder).glob("*.wandb"))
    if not files:
        raise FileNotFoundError(f"{folder} holds no .wandb file")
    out: dict[str, Any] = {"history": [], "config": {}}
    for raw in _records(files[0]):
        rec = pb.Record.FromString(raw)
        kind = rec.WhichOneof("record_type")
        if kind == "run":
            out.update(id=rec.run.run_id, group=rec.run.run_group, job_type=rec.run.job_type)
            out["config"].update({i.key: json.loads(i.value_json) for i in rec.run.config.update})
        elif kind == "history":
            row: dict[str, Any] = {}
            for item in rec.history.item:  # a media value (an image) comes as nested keys: training/_type, ...
                *parents, leaf = list(item.nested_key) or [item.key]
                node = row
                for key in parents:
                    node = node.setdefault(key, {})
                node[leaf] = json.loads(item.value_json)
            out["history"].append({k: v for k, v in row.items() if k == "_step" or not k.startswith("_")})
    return out


__all__ = ["FIGURES", "Tracking", "WandbLog", "read_offline", "reproduction_group"]
