"""The sub-commands behind `python -m experiments`: thin wrappers that read flags and call `s2l_jax`."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import ml_collections


def _need(config: ml_collections.ConfigDict | None, command: str, example: str) -> ml_collections.ConfigDict:
    if config is None:
        raise SystemExit(f"error: `{command}` needs --config, e.g. --config {example}")
    return config


def _out_folder(out: str | None) -> str | None:
    """`out` as given, once it is sure to be (or to become) a folder: a file there, or a file where one of
    its parent folders should be, is an error now rather than after the command's work."""
    if out is None:
        return None
    path = Path(out)
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                where = "is a file" if p == path else f"lies under {p}, which is a file"
                raise SystemExit(f"error: --out {out} {where}; pass a folder")
            break
    return out


def collect_demos(config, checkpoint, out, cli) -> None:
    from s2l_jax.pipeline.demos import collect_expert_demos
    from s2l_jax.pipeline.validate import raise_problems, validate_demos_config

    out = _out_folder(out)
    config = _need(config, "collect_demos", "experiments/configs/pusht.py:default")
    # every problem of the config and of the output folder, up front
    raise_problems(validate_demos_config(config.demos, out or config.run_dir))
    # the task's scripted expert (Push-T, or RoboMimic's lift/can/square); an unknown task is an error
    summary = collect_expert_demos(config.demos, out or config.run_dir, task=config.task)
    print(json.dumps({k: v for k, v in summary.items() if not isinstance(v, list)}, indent=2))


def train(config, checkpoint, out, cli, new_run: bool = False) -> None:
    from s2l_jax.pipeline.stages import make_validator
    from s2l_jax.pipeline.validate import raise_problems, validate_train_config
    from s2l_jax.train.loop import train_and_evaluate

    out = _out_folder(out)
    config = _need(config, "train", "experiments/configs/pusht_teacher.py:cpu")
    # every problem of the config and of the output folder, before any work
    raise_problems(validate_train_config(config, out))
    workdir = out or config.run_dir
    summary = train_and_evaluate(config, workdir, validate=make_validator(config), new_run=new_run)
    print(json.dumps(summary, indent=2))


def eval_overrides(config: ml_collections.ConfigDict | None, cli: dict[str, Any]) -> dict[str, Any]:
    """What `eval` changes in a checkpoint's own settings, as nested dicts (its `eval` and `env` fields).

    Only the values given on the command line (``--config.eval.num_episodes=50``) apply: a config file's
    other eval fields (noise kind, levels, ...) are another run's and would silently replace the
    checkpoint's. ``eval.py`` (no ``task``) adds its variant's ``env.backend``.
    """
    if config is None:
        return {}
    nested: dict[str, Any] = {} if "task" in config else {"env": {"backend": config.env.backend}}
    for path, value in cli.items():
        *parents, leaf = path.split(".")
        node = nested
        for name in parents:
            node = node.setdefault(name, {})
        node[leaf] = value
    ignored = sorted(k for k in nested if k not in ("eval", "env"))
    if ignored:
        print(f"eval: ignoring --config.{{{','.join(ignored)}}}.* (eval reads only eval.* and env.*)")
    return {k: v for k, v in nested.items() if k in ("eval", "env")}


def evaluate(config, checkpoint, out, cli) -> None:
    from s2l_jax.pipeline.checkpoint_eval import evaluate_checkpoint

    out = _out_folder(out)
    if checkpoint is None:
        raise SystemExit("error: `eval` needs --checkpoint DIR (a run's ckpt/ folder)")
    overrides = eval_overrides(config, cli)
    report = evaluate_checkpoint(checkpoint, out or str(Path(checkpoint).parent / "eval"), overrides)
    print(report["table"])


def render(config, checkpoint, out, cli) -> None:
    from s2l_jax.pipeline.checkpoint_eval import render_episode

    path = render_episode(config, checkpoint, out)
    print(f"wrote {path}")


def pipeline(config, checkpoint, out, cli) -> None:
    from s2l_jax.pipeline.main_job import run_pipeline
    from s2l_jax.pipeline.report import format_timing

    out = _out_folder(out)
    config = _need(config, "pipeline", "experiments/configs/pusht_s2l.py:cpu")  # run_pipeline validates it
    if out:
        with config.unlocked():
            config.run_dir = out
    report = run_pipeline(config, overrides=cli)
    print(report["table"])
    print(format_timing(report))
    print(f"report: {config.run_dir}/report.json, plot: {config.run_dir}/report.png")


def sweep(config, checkpoint, out, cli) -> None:
    from s2l_jax.pipeline.sweep import run_student_sweep

    out = _out_folder(out)
    config = _need(config, "sweep", "experiments/configs/pusht_sweep.py:context_noise")
    if out:
        with config.unlocked():
            config.run_dir = out
    print(run_student_sweep(config)["table"])


def figure(config, checkpoint, out, cli) -> None:
    from s2l_jax.pipeline.figures import run_figure

    out = _out_folder(out)
    config = _need(config, "figure", "experiments/configs/figures.py:fig4_pusht")
    if out:
        with config.unlocked():
            config.run_dir = out
    fig = run_figure(config, overrides=cli)
    for claim, v in fig["verdicts"].items():
        print(f"{claim}: {v['verdict']}")


def import_dp_checkpoint(config, checkpoint, out, cli) -> None:
    from s2l_jax.pipeline.dp_import import import_dp

    out = _out_folder(out)
    if checkpoint is None or out is None:
        raise SystemExit(
            "error: `import_dp` needs --checkpoint path/to/epoch=XXXX.ckpt (a DP checkpoint) and --out DIR"
        )
    if not Path(checkpoint).is_file():  # before torch is needed: a wrong path is the likelier mistake
        raise FileNotFoundError(f"no DP checkpoint at {checkpoint}")
    import importlib.util

    if importlib.util.find_spec("torch") is None:
        raise SystemExit(
            "error: `import_dp` reads DP's PyTorch checkpoints with torch, which is not installed: "
            "pip install -e '.[import]'"
        )
    # --config, if given, supplies the train/eval fields (default: experiments/configs/pusht_teacher.py:gpu);
    # everything about the policy itself comes from the DP checkpoint's cfg.
    if config is None:
        from experiments.configs.pusht_teacher import get_config

        config = get_config("gpu")
    result = import_dp(checkpoint, out, base_config=config)
    print(result.summary())
    print(f"evaluate with: python -m experiments eval --checkpoint {result.out_dir}")


def results(config, checkpoint, out, cli) -> None:
    from s2l_jax.pipeline.results_table import README, RESULTS_DOC, update_headline, update_results_doc

    print(update_results_doc(out or RESULTS_DOC, "results"))
    print(update_headline(README, "results"))


COMMANDS: dict[str, Callable] = {
    "results": results,
    "pipeline": pipeline,
    "sweep": sweep,
    "figure": figure,
    "collect_demos": collect_demos,
    "train": train,
    "eval": evaluate,
    "render": render,
    "import_dp": import_dp_checkpoint,
}
