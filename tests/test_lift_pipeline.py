"""RoboMimic S2L: config variants, the progress-based stall rule, and the Lift smoke pipeline end to end."""

import json

import jax
import numpy as np
import pytest

from experiments.configs import can_s2l, lift_s2l, pusht_s2l, pusht_teacher, square_s2l
from s2l_jax.data.normalizer import min_max
from s2l_jax.data.replay_store import load_replay
from s2l_jax.distill.collect import collect_batch
from s2l_jax.envs import TaskSpec, register
from s2l_jax.pipeline.main_job import run_pipeline
from s2l_jax.pipeline.report import format_gaps, format_table
from s2l_jax.policies.decision import DecisionRule, Sampler, make_act_fn
from s2l_jax.policies.diffusion_policy import make_policy


class RisingEnv:
    """Toy env: `progress` rises by 1 per step for 20 steps, then stays flat; `coverage` is always 0."""

    max_steps = 100

    def reset(self, seed: int | None = None) -> np.ndarray:
        self.t = 0
        return np.zeros(20)

    def step(self, action: np.ndarray):
        self.t += 1
        info = {"success": False, "progress": float(min(self.t, 20)), "coverage": 0.0}
        return np.zeros(20), 0.0, self.t >= self.max_steps, info

    def get_state(self) -> np.ndarray:
        return np.array([self.t], np.float64)


register(
    TaskSpec("rising_toy", 20, 2, np.zeros(2), np.full(2, 512.0), RisingEnv.max_steps, 0, make=RisingEnv)
)


def _episode_length(**collect) -> int:
    c = pusht_teacher.get_config("smoke")
    norm = min_max(np.stack([np.zeros(20), np.full(20, 512.0)]))
    policy = make_policy(c, norm, min_max(np.stack([np.zeros(2), np.full(2, 512.0)])))
    params = policy.init_params(jax.random.key(0))
    act = make_act_fn(policy, params, DecisionRule(4, 0.5, n_modes=3), Sampler("ddim", 2))
    cfg = pusht_s2l.collect_config(stall_patience=0)
    cfg.update(collect)
    (ep,) = collect_batch(act, policy, np.array([0]), jax.random.key(0), cfg, "rising_toy")
    assert ep["steps"]["state"].shape == (ep["meta"]["length"], 1)
    return ep["meta"]["length"]


def test_stall_rule_uses_progress_threshold_and_can_be_disabled():
    # progress gains 8 per decision until step 20, then none: with patience 2 the episode stops after the
    # 2nd flat decision (step 40); `coverage`, flat from the start, would have stopped it at step 24
    assert _episode_length(stall_patience=2) == 40
    # a gain must exceed stall_min_improvement: with 100 no decision counts as progress after the first
    assert _episode_length(stall_patience=2, stall_min_improvement=100.0) == 24
    # patience 0 disables the rule: the episode runs to the env's limit, or to collect.max_steps mid-chunk
    assert _episode_length(stall_patience=0) == 100
    assert _episode_length(stall_patience=0, max_steps=53) == 53


@pytest.mark.parametrize("module", [lift_s2l, can_s2l, square_s2l])
def test_robomimic_s2l_variants(module):
    for arg in lift_s2l.VARIANTS:
        c = module.get_config(arg)
        assert c.teacher.task == c.student.task == c.task
        assert c.teacher.policy.context == 0 and c.student.policy.context == 8
        assert c.student.policy.n_action_steps == 1 and c.student.policy.context_noise == 0.2
        assert DecisionRule.from_config(c.collect.rule) == DecisionRule(16, 0.5, n_modes=3)
        assert c.eval.noise_kind == "gaussian" and 0.0 in c.eval.noise_levels
        assert c.eval.teacher_closed_loop  # the student is paired with the closed-loop teacher too
        kind = "unet" if arg == "gpu" else "mlp"
        assert c.teacher.model.kind == c.student.model.kind == kind
    with pytest.raises(ValueError, match="unknown variant"):
        module.get_config("tpu")


def test_report_table_shows_the_success_interval():
    res = {"noise": {"kind": "none", "level": 0.0}, "mean_score": 0.5, "mean_score_ci95": 0.1}
    res.update(success_rate=0.5, success_rate_ci95=[0.4, 0.6], n_episodes=100)
    assert "| teacher | none 0 | - | 0.500 ± 0.100 | 0.50 [0.40, 0.60] | 100 |" in format_table(
        {"eval": {"teacher": [res]}}
    )


@pytest.mark.slow  # robosuite: each evaluation of an untrained policy runs the full 400 steps (~80 s in all)
def test_lift_smoke_pipeline_end_to_end(tmp_path):
    pytest.importorskip("robosuite")
    c = lift_s2l.get_config("smoke")
    c.run_dir = str(tmp_path / "run")
    report = run_pipeline(c, log=lambda *_: None)
    demos = report["demos"]
    assert demos["task"] == "lift" and demos["num_episodes"] == 2 and demos["success_rate"] == 1.0
    assert 30 < demos["mean_length"] < 100  # the expert lifts the cube in about 52 steps
    assert report["rollouts"]["num_episodes"] == 2
    rollouts = load_replay(tmp_path / "run" / "rollouts" / "rollouts.zarr")
    assert rollouts.data["obs"].shape[1] == 19 and rollouts.data["action"].shape[1] == 7
    assert rollouts.data["state"].shape[1] == 32  # MuJoCo (time, qpos, qvel) of each step
    for name in ("teacher", "teacher_closed", "student"):
        results = report["eval"][name]
        assert sorted({r["noise"]["level"] for r in results}) == [0.0, 0.2]
        for r in results:
            assert r["n_episodes"] == len(r["successes"]) == len(r["lengths"]) == 2
            assert r["seeds"] == [100_000, 100_001]
            assert r["mean_score"] == r["success_rate"]  # Lift's score is its binary success
            assert all(0 < n <= 400 for n in r["lengths"])
    sources = [r["context_source"] for r in report["eval"]["student"] if r["noise"]["level"] > 0]
    assert sources == ["commanded", "executed"]
    saved = json.loads((tmp_path / "run" / "report.json").read_text())
    assert set(saved["seconds"]) == {"demos", "teacher", "collect", "student", "eval"}
    # header, rule, 2 rows of each teacher (open and closed loop), 3 student rows
    assert format_table(saved).count("\n") == 8
    # and each student row's gap to each teacher at its noise, paired over the same 2 seeds
    rows = [(0.0, "commanded", 2), (0.2, "commanded", 2), (0.2, "executed", 2)]
    assert [(g["baseline"], g["noise"]["level"], g["context_source"], g["n"]) for g in saved["paired"]] == [
        (base, *row) for base in ("teacher", "teacher_closed") for row in rows
    ]
    assert saved["deviations"] == []  # the smoke variant declares none, so the report has no table of them
    assert saved["table"] == format_table(saved) + "\n\n" + format_gaps(saved["paired"])
    assert (tmp_path / "run" / "report.png").exists() and (tmp_path / "run" / "report.md").exists()


@pytest.mark.slow  # robosuite and DP-layout U-Nets: ~2.5 min on 2 cores
def test_lift_gpu_pipeline_runs_with_dps_unet_layout(tmp_path):
    """The `:gpu` variant (DP's U-Net in bf16 for teacher and student, `bid` on the whole action vector
    beside `gaussian`, DDIM evaluations of the student) at a tiny width, length and episode count."""
    pytest.importorskip("robosuite")
    c = lift_s2l.get_config("gpu")
    c.run_dir = str(tmp_path / "run")
    c.demos.num_episodes, c.demos.workers, c.env.workers = 2, 1, 2
    tiny = {"num_steps": 4, "batch_size": 8, "steps_per_call": 2, "eval_every": 2, "ckpt_every": 2}
    for stage in (c.teacher, c.student):
        stage.model.update({"down_dims": (8, 16, 32), "diffusion_step_embed_dim": 16})
        stage.train.update({**tiny, "warmup_steps": 1})
        stage.eval.update({"val_episodes": 1, "max_steps": 8})
    c.student.train.num_epochs = 0
    c.collect.update({"num_episodes": 2, "num_envs": 2, "max_steps": 8})
    c.eval.num_episodes, c.eval.max_steps = 2, 8
    report = run_pipeline(c, log=lambda *_: None)
    noises = {(r["noise"]["kind"], r["noise"]["level"]) for r in report["eval"]["teacher_closed"]}
    assert noises == {("none", 0.0), ("gaussian", 0.2), ("bid", 1.0)}
    ddim = [f"student_ddim{k}" for k in (1, 3, 8, 15)]
    assert list(report["eval"]) == ["teacher", "teacher_closed", "student", *ddim]
    assert all(r["n_episodes"] == 2 and max(r["lengths"]) <= 8 for rs in report["eval"].values() for r in rs)
    assert report["rollouts"]["num_episodes"] == 2
    assert {d["kind"] for d in report["deviations"]} == {"scale"}
