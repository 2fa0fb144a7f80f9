"""The scaling figure (Fig. 2a): its grid maps onto cell configs and samplers, rows pool and plot as
hand-computed, and the command runs end to end at smoke size."""

import json

import numpy as np
import pytest

from experiments.configs import figures as figure_configs
from s2l_jax.eval.metrics import wilson_ci
from s2l_jax.pipeline.figures import run_figure
from s2l_jax.pipeline.scaling import (
    best_cells,
    check_scaling_config,
    grid,
    plot_scaling,
    sampler_for,
    scaling_rows,
)
from s2l_jax.policies.decision import Sampler
from s2l_jax.train.checkpoint import policy_from_recipe


def test_grid_maps_onto_cell_configs_and_samplers():
    config = figure_configs.get_config("fig2a")
    assert len(grid(config.figure)) == 2 * 3 * 5
    assert config.demos.num_episodes == 1000 and config.eval.num_episodes == 500
    cfgs = check_scaling_config(config)
    assert sorted(cfgs) == [(200, 0), (200, 4), (200, 8), (1000, 0), (1000, 4), (1000, 8)]
    chunk, c4, c8 = cfgs[(200, 0)].policy, cfgs[(200, 4)].policy, cfgs[(1000, 8)].policy
    assert (chunk.context, chunk.horizon, chunk.n_action_steps, chunk.action_offset) == (0, 16, 8, 1)
    assert (c4.context, c4.horizon, c4.n_action_steps, c4.action_offset, c4.context_noise) == (
        4,
        12,
        1,
        0,
        0.2,
    )
    assert (c8.context, c8.horizon) == (8, 8)
    assert cfgs[(200, 4)].data.max_episodes == 200 and cfgs[(1000, 4)].data.max_episodes == 1000
    assert cfgs[(200, 4)].train.num_steps == 30_000  # the gpu teacher's length
    assert cfgs[(200, 4)].run_dir == "runs/pusht_figures_gpu/fig2a/demos200_c4"
    assert sampler_for(cfgs[(200, 0)], 100) == Sampler("ddpm", 100)
    assert sampler_for(cfgs[(200, 0)], 15) == Sampler("ddim", 15)
    assert len(grid(figure_configs.get_config("fig2a,smoke").figure)) == 2 * 2 * 2


def test_a_horizon_the_unet_cannot_take_is_refused_before_any_work():
    config = figure_configs.get_config("fig2a")
    config.figure.contexts = (0, 2)
    with pytest.raises(ValueError, match="multiple of 4, not 14"):
        check_scaling_config(config)
    config = figure_configs.get_config("fig2a")
    config.figure.demos = (200, 2000)
    with pytest.raises(ValueError, match="more than demos"):
        check_scaling_config(config)
    config = figure_configs.get_config("fig2a")
    config.figure.ks = (1, 200)
    with pytest.raises(ValueError, match=r"must lie in \[1, 100\]"):
        check_scaling_config(config)
    with pytest.raises(ValueError, match="unknown figure"):
        figure_configs.get_config("fig2c")


def _cell(demos, c, k, scores, train_seed=0):
    ev = {
        "noise": {"kind": "none", "level": 0.0},
        "scores": list(scores),
        "successes": [s > 0.95 for s in scores],
        "seeds": list(range(len(scores))),
        "sampler": {"method": "ddim", "num_steps": k},
    }
    return {"setting": {"demos": demos, "c": c, "k": k}, "eval": ev, "train_seed": train_seed}


def test_rows_pool_training_seeds_and_plot(tmp_path):
    cells = [
        _cell(200, 8, 100, [0.2, 0.4]),
        _cell(200, 0, 1, [1.0, 0.5, 0.6]),
        _cell(200, 0, 1, [1.0, 0.9, 0.8], train_seed=1),
        _cell(1000, 8, 3, [1.0, 1.0, 0.96, 0.5]),
    ]
    rows = scaling_rows(cells)
    assert [tuple(r["setting"].values()) for r in rows] == [(200, 0, 1), (200, 8, 100), (1000, 8, 3)]
    chunk = rows[0]
    assert chunk["policy"] == "demos_policy" and chunk["seeds"] == [0, 1] and chunk["n_episodes"] == 6
    assert chunk["mean"] == pytest.approx(0.8)
    # z₀.₉₇₅ × sd / √n of (1, .5, .6, 1, .9, .8): sd = 0.2098
    assert chunk["ci95"] == pytest.approx(1.959964 * 0.209762 / np.sqrt(6), rel=1e-5)
    assert chunk["success"] == pytest.approx(2 / 6)
    assert chunk["success_ci95"] == pytest.approx(list(wilson_ci(2, 6)))
    assert rows[2]["success"] == pytest.approx(0.75) and rows[2]["sampler"]["num_steps"] == 3
    best = best_cells(rows)
    assert (best["200"]["c"], best["200"]["k"]) == (0, 1) and (best["1000"]["c"], best["1000"]["k"]) == (8, 3)
    fig = {"name": "fig2a", "rows": rows, "length": 16, "device": "cpu", "commit": "abc"}
    assert plot_scaling(fig, tmp_path / "figure.png").stat().st_size > 0


def test_fig2a_runs_at_smoke_size_and_reuses_its_cells(tmp_path):
    config = figure_configs.get_config("fig2a,smoke")
    config.run_dir = str(tmp_path)
    out = run_figure(config, log=lambda *_: None)
    saved = json.loads((tmp_path / "figures" / "fig2a" / "figure.json").read_text())
    assert saved["rows"] == json.loads(json.dumps(out["rows"]))
    assert (tmp_path / "figures" / "fig2a" / "figure.png").stat().st_size > 0
    assert len(saved["rows"]) == 8
    assert {tuple(r["setting"].values()) for r in saved["rows"]} == set(grid(config.figure))
    assert all(r["n_episodes"] == 3 and r["noise"] == {"kind": "none", "level": 0.0} for r in saved["rows"])
    assert {(r["setting"]["k"], r["sampler"]["method"]) for r in saved["rows"]} == {
        (1, "ddim"),
        (100, "ddpm"),
    }
    for n in (4, 6):  # the first n episodes of the one 6-episode store
        summary = json.loads((tmp_path / "fig2a" / f"demos{n}_c8" / "train_summary.json").read_text())
        assert summary["num_episodes"] == n
    for c in (0, 8):  # a context's two demo counts trained as one vmapped step
        for n in (4, 6):
            summary = json.loads((tmp_path / "fig2a" / f"demos{n}_c{c}" / "train_summary.json").read_text())
            assert summary["models_in_step"] == 2
    again = run_figure(config, log=lambda *_: None)  # every cell cached: the same rows
    assert again["rows"] == out["rows"]


@pytest.mark.slow
def test_fig2a_gpu_cells_run_with_dps_unet_layout(tmp_path):
    """The gpu variant's cells (DP's U-Net in bf16, horizons 16, 12 and 8) at a tiny width and length: the
    smoke figure's MLP cannot show that every horizon fits the U-Net's two halvings."""
    config = figure_configs.get_config("fig2a")
    config.run_dir = str(tmp_path)
    config.figure.demos, config.figure.ks = (4, 6), (1, 100)
    config.demos.num_episodes, config.demos.workers, config.env.workers = 6, 1, 1
    config.demos_policy.model.update({"down_dims": (8, 16, 32), "diffusion_step_embed_dim": 16})
    config.demos_policy.train.update(
        {
            "num_steps": 4,
            "batch_size": 8,
            "steps_per_call": 2,
            "eval_every": 2,
            "ckpt_every": 2,
            "warmup_steps": 1,
        }
    )
    config.demos_policy.eval.update({"val_episodes": 1, "max_steps": 8})
    config.eval.num_episodes, config.eval.max_steps = 1, 8
    out = run_figure(config, log=lambda *_: None)
    assert {tuple(r["setting"].values()) for r in out["rows"]} == set(grid(config.figure))
    assert all(r["n_episodes"] == 1 for r in out["rows"])
    for c, horizon in ((0, 16), (4, 12), (8, 8)):
        summary = json.loads((tmp_path / "fig2a" / f"demos6_c{c}" / "train_summary.json").read_text())
        assert summary["models_in_step"] == 2 and summary["steps"] == 4
        _, cell = policy_from_recipe(tmp_path / "fig2a" / f"demos6_c{c}" / "ckpt")
        assert (cell.policy.context, cell.policy.horizon) == (c, horizon)
        assert (cell.model.kind, cell.model.dtype, cell.model.resample_impl) == ("unet", "bfloat16", "matmul")
