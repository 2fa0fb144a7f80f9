"""Student ablations over a pipeline's cached teacher rollouts (the paper's Fig. 2a / 3a axes).

Each value of one student config field (e.g. ``policy.context_noise`` for Fig. 3a, ``policy.context`` for
Fig. 2a's c axis, ``policy.context_mode`` to compare FiLM with the prefix option) trains a fresh student on
the same ``rollouts.zarr`` and evaluates it at every env-noise level of ``config.eval``. Runs are cached per
value, so an interrupted sweep resumes; results go to ``sweep.json`` and ``sweep.png``.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import ml_collections

from s2l_jax.distill.pipeline import _eval_stage, _train_stage, teacher_checkpoint, warm_start_from_teacher
from s2l_jax.distill.sweep_fields import field_parent
from s2l_jax.eval.run import plot_noise_curve
from s2l_jax.train.checkpoint import write_json_atomic


def _set_field(cfg: ml_collections.ConfigDict, dotted: str, value: Any) -> None:
    node, leaf = field_parent(cfg, dotted)
    with node.unlocked():
        node[leaf] = type(node[leaf])(value) if node[leaf] is not None else value


def apply_sweep_value(cfg: ml_collections.ConfigDict, field: str, value: Any) -> None:
    """Sets every dotted path of `field` ("a.b" or "a.b+c.d") in `cfg` to `value`."""
    for dotted in field.split("+"):
        _set_field(cfg, dotted, value)


def _slug(value: Any) -> str:
    return re.sub(r"[^A-Za-z0-9.\-]+", "_", str(value))


def run_student_sweep(config: ml_collections.ConfigDict, log=print) -> dict[str, Any]:
    """Trains and evaluates one student per value of ``config.sweep.field`` on cached teacher rollouts.

    ``config`` is a pipeline config (``experiments/configs/pusht_s2l.py``) plus ``sweep.field`` (a dotted
    path inside ``config.student``, or several joined by "+" that all take the value, e.g.
    ``diffusion.num_train_steps+diffusion.num_inference_steps``), ``sweep.grid`` and optionally ``sweep.num_steps`` (student training
    steps; 0 keeps the student's own).
    """
    run = Path(config.run_dir)
    store = run / "rollouts" / "rollouts.zarr"
    if not store.exists():
        raise FileNotFoundError(
            f"no teacher rollouts at {store}: run the pipeline with the same --out first "
            f"(python -m experiments pipeline --config ... --out {run})"
        )
    field, values = config.sweep.field, tuple(config.sweep.grid)
    if not values:
        raise ValueError("sweep.grid is empty")
    out = run / f"sweep_{_slug(field)}"
    results: dict[str, Any] = {"field": field, "values": list(values), "runs": {}}
    curves = {}
    for value in values:
        cfg = ml_collections.ConfigDict(config.student.to_dict())
        apply_sweep_value(cfg, field, value)
        warm_start_from_teacher(cfg, teacher_checkpoint(config))
        if config.sweep.get("num_steps", 0):
            n = int(config.sweep.num_steps)
            t = cfg.train
            t.num_steps, t.steps_per_call = n, math.gcd(n, t.steps_per_call)
            t.eval_every = t.eval_every if n % t.eval_every == 0 else n
            t.ckpt_every = t.ckpt_every if n % t.ckpt_every == 0 else n
        workdir = out / _slug(value)
        log(f"sweep {field}={value}: training in {workdir}")
        summary = _train_stage(cfg, store, workdir / "student", log)
        evals = _eval_stage(
            "student", workdir / "student" / "ckpt", config.eval, config.task, workdir / "eval", log
        )
        results["runs"][str(value)] = {"train": summary, "eval": evals}
        curves[f"{field.split('+')[0].split('.')[-1]}={value}"] = [
            r for r in evals if r.get("context_source", "commanded") == "commanded"
        ]
    write_json_atomic(out / "sweep.json", results)
    plot_noise_curve(curves, out / "sweep.png", title=f"{config.task} student sweep over {field}")
    rows = [f"| {field} | noise | context | mean score (95% CI) | success |", "|---|---|---|---|---|"]
    for value, r in results["runs"].items():
        for e in r["eval"]:
            rows.append(
                f"| {value} | {e['noise']['kind']} {e['noise']['level']:g} | {e.get('context_source', '-')} | "
                f"{e['mean_score']:.3f} ± {e['mean_score_ci95']:.3f} | {e['success_rate']:.2f} |"
            )
    results["table"] = "\n".join(rows)
    (out / "sweep.md").write_text(results["table"] + "\n")
    log(f"wrote {out / 'sweep.json'} and {out / 'sweep.png'}")
    return results
