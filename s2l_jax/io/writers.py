"""Metric writers: the JSONL file every run keeps, plus TensorBoard and Weights & Biases where asked for.

    writers = open_writers(("jsonl", "tensorboard"), run_dir, run_id=..., resume_step=0)
    writers.write({"loss": 0.1, "val_score": 0.5}, step=100)        # train/loss, train/val_score
    writers.write({"mean_score": 0.8}, step=4000, prefix="eval/teacher/bid1/")
    writers.close()

`jsonl` appends one JSON object per `write` to `<folder>/metrics.jsonl` (the run's own record, always
kept); `tensorboard` writes event files under `<folder>/tensorboard` with tensorboardX; `wandb` logs to a
W&B run under `<folder>/wandb`, offline unless the environment says otherwise (WANDB_MODE=online, or
`wandb login` plus WANDB_MODE unset and WANDB_API_KEY set) and named by the run's id, so a resumed run
continues its W&B run. The two optional packages come with the `loggers` extra
(``pip install -e '.[loggers]'``); asking for a writer whose package is missing is an error up front.

A run resumed from step s drops whatever its writers recorded after s (the steps it trains again):
`dedupe_jsonl` rewrites the JSONL file, TensorBoard purges the events after s, and W&B keeps its steps
(it refuses a step lower than one it has).
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

WRITERS = ("jsonl", "tensorboard", "wandb")
PACKAGES = {"tensorboard": "tensorboardX", "wandb": "wandb"}
METRICS_FILE = "metrics.jsonl"


def missing_packages(names: Iterable[str]) -> list[str]:
    """The writers in `names` whose optional package is not installed, as "writer (package)"."""
    return [
        f"{n} ({PACKAGES[n]})"
        for n in names
        if n in PACKAGES and importlib.util.find_spec(PACKAGES[n]) is None
    ]


def check_writers(names: Iterable[str]) -> list[str]:
    """Problems with a `train.writers` value: unknown names, writers whose package is missing."""
    names = list(names)
    problems = [f"unknown writer {n!r}; valid: {WRITERS}" for n in names if n not in WRITERS]
    missing = missing_packages(n for n in names if n in WRITERS)
    if missing:
        problems.append(
            f"writer {', '.join(missing)} is not installed: pip install -e '.[loggers]' (or drop it from "
            "train.writers)"
        )
    return problems


def dedupe_jsonl(path: str | os.PathLike, upto_step: int) -> int:
    """Rewrites the JSONL metrics file at `path` keeping the records up to step `upto_step` (the state a
    resumed run starts from), each step once (its last record), and no torn last line; returns how many
    records it dropped. A missing file is left missing."""
    path = Path(path)
    if not path.exists():
        return 0
    kept: dict[Any, str] = {}
    lines = path.read_text().splitlines()
    dropped = 0
    for line in lines:
        try:
            rec = json.loads(line)
            step = rec["step"] if isinstance(rec, dict) else None
        except (json.JSONDecodeError, KeyError):
            dropped += 1
            continue
        if step is None or not isinstance(step, int | float) or step > upto_step:
            dropped += 1
            continue
        if step in kept:
            dropped += 1
            del kept[step]  # the later record of a step replaces the earlier, in its place
        kept[step] = line
    if dropped:
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text("".join(f"{v}\n" for v in kept.values()))
        os.replace(tmp, path)
    return dropped


def _scalars(metrics: Mapping[str, Any]) -> dict[str, float]:
    out = {}
    for k, v in metrics.items():
        if isinstance(v, bool):
            v = float(v)
        if isinstance(v, int | float) and math.isfinite(v):
            out[k] = float(v)
    return out


class _Jsonl:
    def __init__(self, folder: Path, resume_step: int | None):
        self.path = folder / METRICS_FILE
        if resume_step is not None:
            dedupe_jsonl(self.path, resume_step)
        self._f = open(self.path, "a")

    def write(self, metrics: Mapping[str, Any], step: int, prefix: str) -> None:
        record = {"step": int(step), **({"prefix": prefix} if prefix != "train/" else {}), **metrics}
        self._f.write(json.dumps(record, default=float) + "\n")
        self._f.flush()

    def close(self) -> None:
        self._f.close()


class _TensorBoard:
    def __init__(self, folder: Path, resume_step: int | None):
        from tensorboardX import SummaryWriter

        kwargs = {"purge_step": resume_step + 1} if resume_step else {}
        self._w = SummaryWriter(logdir=str(folder / "tensorboard"), **kwargs)

    def write(self, metrics: Mapping[str, Any], step: int, prefix: str) -> None:
        for k, v in _scalars(metrics).items():
            self._w.add_scalar(f"{prefix}{k}", v, global_step=int(step))
        self._w.flush()

    def close(self) -> None:
        self._w.close()


class _Wandb:
    def __init__(self, folder: Path, run_id: str, run_name: str, config: Mapping[str, Any] | None):
        import wandb

        (folder / "wandb").mkdir(parents=True, exist_ok=True)
        mode = os.environ.get("WANDB_MODE") or ("online" if os.environ.get("WANDB_API_KEY") else "offline")
        self._run = wandb.init(
            project=os.environ.get("WANDB_PROJECT", "s2l_jax"),
            dir=str(folder),
            id=run_id or None,
            name=run_name or None,
            resume="allow",
            mode=mode,
            config=dict(config or {}),
            reinit="create_new",
        )
        self._last = -1

    def write(self, metrics: Mapping[str, Any], step: int, prefix: str) -> None:
        values = {f"{prefix}{k}": v for k, v in _scalars(metrics).items()}
        if values and int(step) >= self._last:  # W&B keeps the first record of a step it has passed
            self._run.log(values, step=int(step))
            self._last = int(step)

    def close(self) -> None:
        self._run.finish()


class Writers:
    """The writers of one run folder; `write` sends one step's metrics to each."""

    def __init__(self, writers: list[Any]):
        self._writers = writers

    def write(self, metrics: Mapping[str, Any], step: int, prefix: str = "train/") -> None:
        for w in self._writers:
            w.write(metrics, step, prefix)

    def close(self) -> None:
        for w in self._writers:
            w.close()
        self._writers = []

    def __enter__(self) -> Writers:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_writers(
    names: Iterable[str],
    folder: str | os.PathLike,
    *,
    run_id: str = "",
    run_name: str = "",
    config: Mapping[str, Any] | None = None,
    resume_step: int | None = None,
    jsonl: bool = True,
) -> Writers:
    """The writers `names` (see WRITERS) for the run in `folder`. `jsonl` False leaves out the JSONL file
    (an evaluation, whose results have their own files). `resume_step`: the step a resumed run restarts
    from, after which earlier records are dropped. Raises ValueError for an unknown or missing writer."""
    names = list(dict.fromkeys(names))
    problems = check_writers(names)
    if problems:
        raise ValueError("train.writers: " + "; ".join(problems))
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out: list[Any] = []
    try:
        if jsonl:
            out.append(_Jsonl(folder, resume_step))
        if "tensorboard" in names:
            out.append(_TensorBoard(folder, resume_step))
        if "wandb" in names:
            out.append(_Wandb(folder, run_id, run_name, config))
    except BaseException:
        Writers(out).close()
        raise
    return Writers(out)
