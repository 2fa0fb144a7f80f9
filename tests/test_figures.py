"""Figure rows pool training seeds, pair students with both teacher baselines, and read the claims as
pre-registered; the figure commands run end to end at smoke size."""

import json

import numpy as np
import pytest

from experiments.configs import figures as figure_configs
from s2l_jax.pipeline.figures import (
    _NOT_REUSED,
    _run_config,
    figure_rows,
    run_figure,
    sweep_config,
    verdicts,
    work_devices,
)


def _eval(kind, level, scores, seeds=(1, 2, 3), source="commanded"):
    return {
        "noise": {"kind": kind, "level": level},
        "context_source": source,
        "scores": list(scores),
        "successes": [s > 0.95 for s in scores],
        "seeds": list(seeds),
    }


def _cell(policy, ev, teacher_seed=0, student_seed=0, setting=None):
    return {
        "setting": setting or {},
        "policy": policy,
        "eval": ev,
        "teacher_seed": teacher_seed,
        "student_seed": student_seed,
    }


def test_rows_pool_seeds_and_pair_students_with_each_teacher():
    cells = [
        _cell("teacher", _eval("none", 0.0, [0.9, 0.8, 1.0])),
        _cell("teacher_closed", _eval("none", 0.0, [0.5, 0.5, 0.5])),
        _cell("student", _eval("none", 0.0, [0.8, 0.8, 0.9]), student_seed=0),
        _cell("student", _eval("none", 0.0, [1.0, 0.8, 0.9]), student_seed=1),
    ]
    rows = {r["policy"]: r for r in figure_rows(cells)}
    student = rows["student"]
    assert student["n_episodes"] == 6 and student["seeds"] == [(0, 0), (0, 1)]
    assert student["mean"] == pytest.approx(np.mean([0.8, 0.8, 0.9, 1.0, 0.8, 0.9]))
    # per test seed, the mean over the two students minus the teacher: (−0.0, 0.0, −0.1)
    assert student["minus_teacher"]["mean"] == pytest.approx(np.mean([0.0, 0.0, -0.1]))
    assert student["minus_teacher"]["n"] == 3
    assert student["minus_teacher_closed"]["mean"] == pytest.approx(np.mean([0.4, 0.3, 0.4]))
    assert rows["teacher"]["success"] == pytest.approx(1 / 3)


def test_verdicts_follow_the_preregistered_reading():
    level = [0.6, 0.7, 0.8, 0.7]
    cells = [
        _cell("teacher", _eval("none", 0.0, level, seeds=(1, 2, 3, 4))),
        _cell(
            "student",
            _eval("none", 0.0, [v + d for v, d in zip(level, (0.01, -0.01, 0.0, 0.0))], seeds=(1, 2, 3, 4)),
        ),
        _cell("teacher", _eval("bid", 1.0, [0.3, 0.4, 0.3, 0.4], seeds=(1, 2, 3, 4))),
        _cell("teacher_closed", _eval("bid", 1.0, [0.8, 0.9, 0.8, 0.9], seeds=(1, 2, 3, 4))),
        _cell("student", _eval("bid", 1.0, [0.6, 0.7, 0.6, 0.7], seeds=(1, 2, 3, 4))),
    ]
    v = verdicts(figure_rows(cells))
    assert v["static_match"]["verdict"] == "reproduced"
    assert v["stochastic_win"]["verdict"] == "reproduced only against the open-loop teacher"
    worse = [_cell("student", _eval("none", 0.0, [x - 0.2 for x in level], seeds=(1, 2, 3, 4))), *cells[2:]]
    assert verdicts(figure_rows([cells[0], *worse]))["static_match"]["verdict"] == "not reproduced"


def test_figure_device_is_the_one_that_computed_the_cells(tmp_path):
    # the GPU ran every stage; a later CPU invocation only found them cached and assembled the figure
    gpu = {"started": "a", "seconds": {"teacher": 260.0, "student": 560.0}, "machine": {"devices": ["H200"]}}
    cpu = {"started": "b", "seconds": {"teacher": 0.1, "student": 0.2}, "machine": {"devices": ["cpu"]}}
    sweep = tmp_path / "sweep_train_seed" / "1" / "student"
    sweep.mkdir(parents=True)
    (sweep / "train_summary.json").write_text(json.dumps({"device": "H100"}))
    assert work_devices({"invocations": [gpu, cpu]}, tmp_path) == {"H200", "H100"}
    assert work_devices({"invocations": [cpu]}, tmp_path / "none") == {"cpu"}


# the figure commands' smoke runs are part of CI (about 2 minutes on 2 cores)
def test_every_figure_runs_at_smoke_size(tmp_path):
    for name in ("fig4_pusht", "fig2b", "fig3a", "fig3b"):
        config = figure_configs.get_config(f"{name},smoke")
        config.run_dir = str(tmp_path)
        if name == "fig3a":  # the run's own σ (0.2) is the pipeline's student, not trained again
            config.figure.sweep_grid = (0.0, 0.2)
        lines: list[str] = []
        out = run_figure(config, log=lambda *a, lines=lines: lines.append(" ".join(map(str, a))))
        if name == "fig4_pusht":  # student seed 1 trains with the pipeline's, then the sweep finds it
            assert "sweep: 2 students train as one vmapped step" in lines
            assert lines.index("student: cached (40 steps)") > lines.index(
                "sweep: 2 students train as one vmapped step"
            )
            curves = out[
                "validation"
            ]  # every training's validation, by epoch (the smoke student's: 2 points)
            assert [p["step"] for p in curves["teacher_seed0/student"]] == [20, 40]
            assert "teacher_seed0/sweep_train.seed/1/student" in curves
            assert (tmp_path / "figures" / name / "validation.png").stat().st_size > 0
        saved = json.loads((tmp_path / "figures" / name / "figure.json").read_text())
        assert saved["rows"] == json.loads(json.dumps(out["rows"]))
        assert (tmp_path / "figures" / name / "figure.png").stat().st_size > 0
        policies = {r["policy"] for r in saved["rows"]}
        assert {"teacher", "teacher_closed", "student"} <= policies
        if name == "fig2b":
            assert {(r["noise"]["kind"], r["noise"]["level"]) for r in saved["rows"]} >= {
                ("bid", 0.5),
                ("bid_step", 1.0),
            }
        if name in ("fig3a", "fig3b"):
            assert any(r["setting"] for r in saved["rows"])
        if name == "fig3b":  # its collections follow the run's at once; its students train in the run's stage
            order = [
                next(i for i, line in enumerate(lines) if line.startswith(prefix))
                for prefix in (
                    "teacher rollouts: ",
                    "sweep collect.rule.mode_coef=-0.5: teacher rollouts in ",
                    "sweep collect.rule.mode_coef=0.0: teacher rollouts in ",
                    "sweep: 2 students train as one vmapped step",
                    "student none 0 (commanded)",
                )
            ]
            assert order == sorted(order)
            # its validation curves: its own trainings, not fig3a's σ sweep run in the same folder before
            assert (tmp_path / "teacher_seed0" / "sweep_policy.context_noise" / "0.0" / "student").is_dir()
            assert {k.split("/")[1] for k in saved["validation"]} == {
                "teacher", "student", "sweep_collect.rule.mode_coef"
            }  # fmt: skip
        if name == "fig3a":
            settings = {r["setting"].get("policy.context_noise") for r in saved["rows"] if r["setting"]}
            assert settings == {0.0, 0.2}
            swept = {p.name for p in (tmp_path / "teacher_seed0" / "sweep_policy.context_noise").iterdir()}
            assert "0.2" not in swept and "0.0" in swept
            own = next(r for r in saved["rows"] if r["setting"] == {"policy.context_noise": 0.2})
            pipeline = next(r for r in saved["rows"] if not r["setting"] and r["policy"] == "student"
                            and r["noise"] == own["noise"] and r["context_source"] == own["context_source"])  # fmt: skip
            assert own["mean"] == pipeline["mean"]


@pytest.mark.parametrize(
    "figure, picked, grid, reused",
    [
        ("fig4_pusht", {"student_seeds": (0, 1, 2)}, (1, 2), None),
        ("fig4_pusht", {"student_seeds": (2,)}, (2,), None),  # a session's share of the seeds
        ("fig4_pusht", {"student_seeds": (0,)}, None, None),  # the pipeline's own student only
        ("fig3b", {}, (-0.5, 0.0, 1.0), 0.5),
        ("fig3b", {"sweep_grid": (0.0, 1.0)}, (0.0, 1.0), None),
        ("fig3b", {"sweep_grid": (-0.5, 0.5)}, (-0.5,), 0.5),
    ],
)
def test_sweep_config_trains_the_students_beyond_the_pipelines(figure, picked, grid, reused):
    config = figure_configs.get_config(figure)
    config.figure.update(picked)
    run = _run_config(config, int(config.figure.teacher_seeds[0]))
    cfg, own = sweep_config(run, config.figure)
    assert (None if cfg is None else tuple(cfg.sweep.grid)) == grid
    assert (None if own is _NOT_REUSED else own) == reused
