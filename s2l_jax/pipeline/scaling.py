"""The scaling figure (Fig. 2a): policies trained directly on expert demos over a (demos, c, k) grid.

A scaling config (experiments/configs/figures.py `scaling_config`) names demo counts, context lengths c at a
fixed modeling length l = c + h, and refinement steps k. One store of expert demos serves every count (its
first n episodes); each (demos, c) cell trains the config's `demos_policy` with c and h set (`cell_config`),
and is evaluated in the static env with each k (`sampler_for`); the cells of one c train as one vmapped step
(`context_groups`). Training and evaluation are the pipeline's cached stages, in `<run_dir>/<name>/`, so the
figure builds over several calls; `figures/<name>/figure.json` holds one row per (demos, c, k) and
`figure.png` plots score against k.
"""

from __future__ import annotations

import copy
from collections import defaultdict
from pathlib import Path
from typing import Any

import jax
import ml_collections
import numpy as np

from s2l_jax.eval.metrics import mean_ci, wilson_ci
from s2l_jax.eval.plots import save_figure
from s2l_jax.io import write_json_atomic
from s2l_jax.io.lock import FolderLock
from s2l_jax.pipeline.checkpoint_eval import eval_setup
from s2l_jax.pipeline.demos import collect_expert_demos
from s2l_jax.pipeline.figures import _commit
from s2l_jax.pipeline.stages import _eval_stage, train_stages
from s2l_jax.pipeline.validate import raise_problems, validate_train_config
from s2l_jax.policies.decision import DecisionRule, Sampler

POLICY = "demos_policy"


def grid(fig: ml_collections.ConfigDict) -> list[tuple[int, int, int]]:
    """Every (demos, c, k) cell of the figure, in the order the rows are written."""
    return [(int(n), int(c), int(k)) for n in fig.demos for c in fig.contexts for k in fig.ks]


def cell_folder(config: ml_collections.ConfigDict, demos: int, context: int) -> Path:
    return Path(config.run_dir) / config.figure.name / f"demos{demos}_c{context}"


def cell_config(config: ml_collections.ConfigDict, demos: int, context: int) -> ml_collections.ConfigDict:
    """The training config of the (demos, c) cell: `demos_policy` on the store's first `demos` episodes,
    predicting h = l − c actions; c = 0 keeps its chunk (and its executed actions and offset), c > 0
    conditions on c commanded actions with the figure's context noise and executes 1 from the current step."""
    fig = config.figure
    cfg = copy.deepcopy(config.demos_policy)
    with cfg.unlocked():
        cfg.run_dir = str(cell_folder(config, demos, context))
        cfg.data.max_episodes = demos
        cfg.policy.horizon = int(fig.length) - context
        if context:
            cfg.policy.update(
                {"context": context, "context_noise": float(fig.context_noise), "n_action_steps": 1,
                 "action_offset": 0}
            )  # fmt: skip
    return cfg


def context_groups(
    cells: dict[tuple[int, int], ml_collections.ConfigDict],
) -> dict[int, list[tuple[int, ml_collections.ConfigDict]]]:
    """The cells of each context length c, in the grid's order: {c: [(demos, config)]}. A context's cells
    share their shapes and step count and differ only in their data, so they can train as one vmapped
    step (`stages.train_stages`)."""
    out: dict[int, list[tuple[int, ml_collections.ConfigDict]]] = defaultdict(list)
    for (n, c), cfg in cells.items():
        out[c].append((n, cfg))
    return dict(sorted(out.items()))


def sampler_for(cfg: ml_collections.ConfigDict, k: int) -> Sampler:
    """k refinement steps: the trained DDPM sampler at k = its training steps, else DDIM with k steps."""
    return Sampler("ddpm", k) if k == int(cfg.diffusion.num_train_steps) else Sampler("ddim", k)


def check_scaling_config(
    config: ml_collections.ConfigDict,
) -> dict[tuple[int, int], ml_collections.ConfigDict]:
    """Every cell's training config, after one ValueError naming every problem of any of them (before the
    demos are collected, so a horizon the U-Net cannot take does not surface after an hour)."""
    fig = config.figure
    problems = []
    if max(fig.demos) > config.demos.num_episodes:
        problems.append(f"figure.demos {tuple(fig.demos)} asks for more than demos.num_episodes")
    steps = int(config.demos_policy.diffusion.num_train_steps)
    if not all(1 <= int(k) <= steps for k in fig.ks):
        problems.append(f"figure.ks {tuple(fig.ks)}: each k must lie in [1, {steps}] (the trained steps)")
    cells = {}
    for n in fig.demos:
        for c in fig.contexts:
            cfg = cells[(int(n), int(c))] = cell_config(config, int(n), int(c))
            check = copy.deepcopy(cfg)
            with check.unlocked():
                check.data.path = ""  # the store is collected later
            tag = f"cell demos={n}, c={c}"
            problems += [f"{tag}: {p}" for p in validate_train_config(check)]
            h = int(cfg.policy.horizon)
            if cfg.model.kind == "unet" and h % 4:
                problems.append(f"{tag}: DP's U-Net needs a horizon that is a multiple of 4, not {h}")
    raise_problems(problems, "the scaling figure's config")
    return cells


def run_scaling_figure(config: ml_collections.ConfigDict, log=print) -> dict[str, Any]:
    """Collects the demos, trains and evaluates every cell of `config.figure` (cached in
    `<run_dir>/<name>/`), and writes `<run_dir>/figures/<name>/figure.json` and `figure.png`."""
    fig = config.figure
    cfgs = check_scaling_config(config)
    root = Path(config.run_dir) / fig.name
    cells: list[dict[str, Any]] = []
    with FolderLock(root, "figure", log=log):
        demos = collect_expert_demos(config.demos, root / "demos", task=config.task)
        log(f"demos: {demos['num_episodes']} episodes, success {demos['success_rate']:.2f}")
        setup = eval_setup(config, config.eval)
        evals: dict[tuple[int, int], list[list[dict[str, Any]]]] = {}
        for c, members in context_groups(cfgs).items():
            # a context's cells differ only in their data: one vmapped step, then their evaluations
            jobs = [(cfg, root / "demos" / "demos.zarr", cell_folder(config, n, c)) for n, cfg in members]
            train_stages(jobs, bool(fig.get("multi_model", True)), int(fig.get("max_models", 8)), log)
            for (n, _), (cfg, _, workdir) in zip(members, jobs):
                evals[(n, c)] = [_eval_cell(config, setup, workdir, cfg, int(k), log) for k in fig.ks]
        for (n, c), cfg in cfgs.items():  # rows in the grid's order
            for k, res in zip(fig.ks, evals[(n, c)]):
                setting = {"demos": n, "c": c, "k": int(k)}
                cells += [{"setting": setting, "eval": r, "train_seed": int(cfg.train.seed)} for r in res]
    rows = scaling_rows(cells)
    out = {
        "name": fig.name,
        "reading": fig.reading,
        "verdicts": {},  # read as seen (the config's pre-registered reading)
        "best": best_cells(rows),
        "rows": rows,
        "commit": _commit(),
        "device": jax.devices()[0].device_kind,
        "length": int(fig.length),
        "deviations": [dict(d) for d in config.get("deviations", ())],
    }
    folder = Path(config.run_dir) / "figures" / fig.name
    write_json_atomic(folder / "figure.json", out)
    plot_scaling(out, folder / "figure.png")
    for n, b in out["best"].items():
        log(f"{n} demos: best c={b['c']}, k={b['k']}: {b['mean']:.3f} ± {b['ci95']:.3f}")
    log(f"wrote {folder / 'figure.json'} and {folder / 'figure.png'} ({len(rows)} rows)")
    return out


def _eval_cell(config, setup, workdir: Path, cfg, k: int, log) -> list[dict[str, Any]]:
    """A cell's static-env evaluation with k refinement steps (cached in its `eval/`)."""
    return _eval_stage(
        f"{POLICY}_k{k}", workdir / "ckpt", config.eval, setup, workdir / "eval", log, DecisionRule(),
        sampler_for(cfg, k), levels=(0.0,),
    )  # fmt: skip


def scaling_rows(cells: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (demos, c, k, noise), pooling the episodes of every training seed: mean score with its
    95% CI, success rate with its Wilson interval, the sampler that ran."""
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for cell in cells:
        s, noise = cell["setting"], cell["eval"]["noise"]
        groups[(s["demos"], s["c"], s["k"], noise["kind"], float(noise["level"]))].append(cell)
    rows = []
    for (n, c, k, kind, level), members in sorted(groups.items()):
        scores = np.concatenate([m["eval"]["scores"] for m in members])
        successes = np.concatenate([m["eval"]["successes"] for m in members]).astype(bool)
        mean, half = mean_ci(scores)
        lo, hi = wilson_ci(int(successes.sum()), len(successes))
        rows.append(
            {
                "setting": {"demos": n, "c": c, "k": k},
                "policy": POLICY,
                "noise": {"kind": kind, "level": level},
                "sampler": members[0]["eval"].get("sampler"),
                "mean": mean,
                "ci95": half,
                "success": float(successes.mean()),
                "success_ci95": [lo, hi],
                "n_episodes": len(scores),
                "seeds": sorted({m["train_seed"] for m in members}),
            }
        )
    return rows


def best_cells(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per demo count, the (c, k) of the highest mean score with its CI (a description, not a verdict)."""
    out: dict[str, dict[str, Any]] = {}
    for r in rows:
        n = str(r["setting"]["demos"])
        if n not in out or r["mean"] > out[n]["mean"]:
            out[n] = {"c": r["setting"]["c"], "k": r["setting"]["k"], "mean": r["mean"], "ci95": r["ci95"]}
    return out


def plot_scaling(fig: dict[str, Any], path: Path) -> Path:
    """Mean score (± 95% CI) against k, one line per c, one panel per demo count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    rows = fig["rows"]
    counts = sorted({r["setting"]["demos"] for r in rows})
    f, axes = plt.subplots(1, max(len(counts), 1), figsize=(4 * max(len(counts), 1), 3.2), sharey=True)
    for ax, n in zip(np.atleast_1d(axes), counts):
        for c in sorted({r["setting"]["c"] for r in rows if r["setting"]["demos"] == n}):
            line = sorted(
                (r for r in rows if r["setting"]["demos"] == n and r["setting"]["c"] == c),
                key=lambda r: r["setting"]["k"],
            )
            ks = [r["setting"]["k"] for r in line]
            es = [0.0 if np.isnan(r["ci95"]) else r["ci95"] for r in line]
            ax.errorbar(ks, [r["mean"] for r in line], yerr=es, marker="o", capsize=2, label=f"c={c}")
        ax.set_xscale("log")
        ax.set_xticks(sorted({r["setting"]["k"] for r in rows}), minor=False)
        ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.set_xlabel("refinement steps k")
        ax.set_title(f"{n} demos, l = c + h = {fig['length']}", fontsize=8)
        ax.legend(fontsize=7)
    np.atleast_1d(axes)[0].set_ylabel("mean score")
    np.atleast_1d(axes)[0].set_ylim(0, 1.02)
    f.suptitle(f"{fig['name']}\n{fig['device']}, {fig['commit']}", fontsize=8)
    return save_figure(f, path)
