"""Teacher collection, the context student's training data, the pipeline configs and their sweeps.

The smoke pipeline end to end: tests/test_pipeline_smoke.py; its stages' caches and report, unit by unit:
tests/test_pipeline_stages.py and tests/test_pipeline_report.py.
"""

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from experiments.configs import lift_s2l, pusht_s2l, pusht_sweep, pusht_teacher
from s2l_jax.data.normalizer import min_max
from s2l_jax.data.training_set import build_training_set
from s2l_jax.distill.collect import collect_batch
from s2l_jax.io.machine import StageClock
from s2l_jax.pipeline.main_job import check_pipeline_config
from s2l_jax.pipeline.report import format_timing, stage_history
from s2l_jax.pipeline.sweep import apply_sweep_value, training_seeds
from s2l_jax.policies.decision import DecisionRule, Sampler, make_act_fn
from s2l_jax.policies.diffusion_policy import make_policy


def _tiny_policy(context: int = 0, noise: float = 0.0):
    c = pusht_teacher.get_config("smoke")
    if context:
        c = pusht_s2l.student_from(c)
        c.policy.context_noise = noise
    obs_norm = min_max(np.stack([np.zeros(20), np.full(20, 512.0)]))
    act_norm = min_max(np.stack([np.zeros(2), np.full(2, 512.0)]))
    policy = make_policy(c, obs_norm, act_norm)
    return policy, policy.init_params(jax.random.key(0))


def _collect_cfg(**kw):
    cfg = pusht_s2l.collect_config(stall_patience=3)
    cfg.store_candidates = True
    cfg.update(kw)
    return cfg


def test_collected_episode_fields_and_stall_rule():
    policy, params = _tiny_policy()
    cfg = _collect_cfg()
    act = make_act_fn(policy, params, DecisionRule(16, 0.5, n_modes=3), Sampler("ddim", 2))
    eps = collect_batch(act, policy, np.array([100000, 100001]), jax.random.key(0), cfg, "pusht")
    for ep in eps:
        t = ep["steps"]["action"].shape[0]
        decisions = ep["extras"]["chunk"].shape[0]
        assert ep["steps"]["obs"].shape == (t, 20) and ep["steps"]["state"].shape == (t, 5)
        assert decisions == -(-t // 8)  # ceil: 8 executed actions per decision
        assert ep["extras"]["chunk"].shape[1:] == (16, 2)
        assert ep["extras"]["candidates"].shape == (decisions, 16, 16, 2)
        np.testing.assert_allclose(ep["extras"]["density"].sum(-1), 1.0, rtol=1e-5)
        # executed actions are chunk[1:9] of each decision's chosen chunk (DP's convention)
        np.testing.assert_allclose(ep["steps"]["action"][:8], ep["extras"]["chunk"][0, 1:9], rtol=1e-6)
        # an untrained policy barely moves the block: the stall rule ends the episode early, flagged
        assert ep["meta"]["stalled"] and t < 300
        assert 0 < ep["meta"]["mean_chosen_density"] < 1


def test_student_labels_hold_each_steps_action_where_the_policy_executes():
    # a warm-started student keeps the teacher's window (16 actions, offset 1): the slot it executes must
    # hold the step's own commanded action in training, not the next one
    c = pusht_s2l.student_from(pusht_teacher.get_config("smoke"))
    c.policy.horizon, c.policy.action_offset = 4, 1
    norm = min_max(np.stack([np.zeros(2), np.full(2, 512.0)]))
    policy = make_policy(c, min_max(np.stack([np.zeros(20), np.full(20, 512.0)])), norm)
    rng = np.random.default_rng(1)
    obs, acts = rng.uniform(0, 512, (30, 20)), rng.uniform(0, 512, (30, 2))
    data = build_training_set(obs, acts, np.array([12, 30]), policy.spec, policy.obs_norm, norm)
    executed = np.asarray(policy.executed(data["action"]))  # (30, 1, 2), normalized
    np.testing.assert_allclose(np.asarray(norm.unnormalize(executed[:, 0])), acts, rtol=1e-5, atol=1e-3)
    # the slot before it is the previous action (the episode's first at its start)
    prev = np.asarray(norm.unnormalize(data["action"][:, 0]))
    np.testing.assert_allclose(prev[[0, 5, 12, 13]], acts[[0, 4, 12, 12]], rtol=1e-5, atol=1e-3)


def test_context_noise_is_fresh_per_use():
    rng = np.random.default_rng(0)
    policy, params = _tiny_policy(context=8, noise=0.2)
    obs, acts = rng.uniform(0, 512, (40, 20)), rng.uniform(0, 512, (40, 2))
    data = build_training_set(obs, acts, np.array([15, 40]), policy.spec, policy.obs_norm, policy.action_norm)
    assert data["context"].shape == (40, 8, 2) and data["action"].shape == (40, 1, 2)
    # step t of an episode has min(t, 8) real context actions: episode 2 (25 steps) has 0+1+..+7 + 8*17
    assert not data["context_mask"][0].any() and data["context_mask"][15:].sum() == 28 + 8 * 17
    batch = jax.tree.map(jnp.asarray, data)
    # zero-initialised output layers ignore the condition; perturb them so the context matters
    leaves, tree = jax.tree.flatten(params)
    keys = jax.random.split(jax.random.key(9), len(leaves))
    params = tree.unflatten([x + 0.1 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)])
    l1, _ = policy.loss(params, batch, jax.random.key(1))
    l2, _ = policy.loss(params, batch, jax.random.key(2))
    clean, _ = _tiny_policy(context=8, noise=0.0)
    l3, _ = clean.loss(params, batch, jax.random.key(1))
    l4, _ = clean.loss(params, batch, jax.random.key(1))
    assert float(l1) != float(l3)  # the same key with and without context noise differ
    assert float(l3) == float(l4) and float(l1) != float(l2)


def test_format_timing_sums_the_stages():
    report = {
        "seconds": {"demos": 30.4, "teacher": 95.0},
        "cpu_seconds": {"demos": 50.0, "teacher": 180.2},
        "machine": {"cpu": "AMD EPYC", "cores": 2, "devices": ["cpu"]},
    }
    assert (
        format_timing(report)
        == "stages: demos 30 s, teacher 95 s; 2:05 in all, 230 CPU s (AMD EPYC, 2 cores, cpu)"
    )
    del report["cpu_seconds"], report["machine"]  # a report from before those records
    assert format_timing(report) == "stages: demos 30 s, teacher 95 s; 2:05 in all"
    assert format_timing({}) == ""
    report["invocations"] = [{"started": "a"}, {"started": "b"}]
    report["stage_seconds"] = {"demos": 30.4, "teacher": 300.0}  # the first invocation trained longer
    assert (
        format_timing(report) == "stages: demos 30 s, teacher 95 s; 2:05 in all; 2 invocations, 5:30 in all"
    )


def test_stage_history_replaces_this_invocation_and_keeps_the_others():
    clock = StageClock()
    clock.wall, clock.cpu = {"demos": 2.0}, {"demos": 3.0}
    legacy = {"seconds": {"demos": 40.0, "teacher": 500.0}, "cpu_seconds": {"demos": 70.0}}
    first = stage_history(legacy, clock, {"cpu": "x"})
    # a report from before the history becomes its first entry; this invocation comes last
    assert [r["started"] for r in first] == [None, clock.started]
    assert first[0]["seconds"] == {"demos": 40.0, "teacher": 500.0} and first[1]["seconds"] == {"demos": 2.0}
    clock.wall["teacher"] = 7.0  # the same invocation writes its report again, later
    again = stage_history({"invocations": first}, clock, {"cpu": "x"})
    assert len(again) == 2 and again[1]["seconds"] == {"demos": 2.0, "teacher": 7.0}
    assert stage_history({}, clock, {})[0]["started"] == clock.started


def test_prefix_context_mode_trains_and_samples():
    c = pusht_s2l.student_from(pusht_teacher.get_config("smoke"))
    c.policy.context_mode = "prefix"
    obs_norm = min_max(np.stack([np.zeros(20), np.full(20, 512.0)]))
    act_norm = min_max(np.stack([np.zeros(2), np.full(2, 512.0)]))
    policy = make_policy(c, obs_norm, act_norm)
    assert policy.spec.sample_horizon == 9 and policy.spec.cond_dim == 40  # context enters along time
    params = policy.init_params(jax.random.key(0))
    rng = np.random.default_rng(1)
    obs, acts = rng.uniform(0, 512, (30, 20)), rng.uniform(0, 512, (30, 2))
    data = build_training_set(obs, acts, np.array([30]), policy.spec, obs_norm, act_norm)
    loss, _ = policy.loss(params, jax.tree.map(jnp.asarray, data), jax.random.key(2))
    assert np.isfinite(float(loss))
    chunk = policy.predict(
        params,
        jnp.asarray(obs[:2].reshape(1, 2, 20)),
        jax.random.key(3),
        jnp.asarray(acts[:8][None]),
        jnp.ones((1, 8), bool),
    )
    assert chunk.shape == (1, 1, 2)


def test_sweep_sets_tied_fields():
    sw = pusht_sweep.get_config("diffusion_steps,cpu")
    student = ml_collections.ConfigDict(sw.student.to_dict())
    apply_sweep_value(student, sw.sweep.field, 20)
    assert (student.diffusion.num_train_steps, student.diffusion.num_inference_steps) == (20, 20)
    with pytest.raises(KeyError, match="no 'nope'"):
        apply_sweep_value(student, "diffusion.nope+policy.context", 1)


def test_pusht_pipeline_variants_pick_their_teacher():
    # every variant distils its teacher into a student of the same denoiser family
    kinds = {v: (pusht_s2l.get_config(v).teacher.model.kind, pusht_s2l.get_config(v).student.model.kind)
             for v in pusht_s2l.VARIANTS}  # fmt: skip
    assert kinds == {
        "paper": ("unet", "unet"),
        "gpu": ("unet", "unet"),
        "cpu": ("unet", "unet"),
        "cpu_plus": ("unet", "unet"),
        "smoke": ("mlp", "mlp"),
    }
    assert pusht_teacher.get_config("cpu").model.down_dims == (32, 64, 128)
    plus, cpu = pusht_s2l.get_config("cpu_plus"), pusht_s2l.get_config("cpu")
    assert plus.teacher.model.down_dims == cpu.teacher.model.down_dims == (32, 64, 128)
    assert plus.teacher.train.num_steps == cpu.teacher.train.num_steps == 4000
    # cpu_plus's student is warm-started from its teacher, so it predicts the teacher's window; the
    # cpu student trains from scratch, the U-Net's 4 actions executing 1 (the paper's h=1)
    assert (plus.student.policy.horizon, plus.student.policy.action_offset) == (16, 1)
    assert plus.student.init_from_teacher and not cpu.student.init_from_teacher
    assert (cpu.student.policy.horizon, cpu.student.policy.action_offset) == (4, 0)
    assert plus.teacher.eval.val_episodes == 0 and cpu.teacher.eval.val_episodes == 20
    assert plus.student.eval.val_episodes == 20  # the student still validates (two checkpoints to choose)
    assert (plus.student.train.num_epochs, plus.student.train.num_steps) == (0, 1000)
    assert plus.student.train.eval_every == 500
    for c in (plus, cpu):
        assert (c.student.diffusion.sampler, c.student.diffusion.num_inference_steps) == ("ddim", 3)
    paper = pusht_s2l.get_config("paper")
    assert (paper.student.diffusion.sampler, paper.student.diffusion.num_inference_steps) == ("ddpm", 100)
    # cpu_plus's student executes, of 4 draws, the one acting farthest from the agent; the others draw
    # once (the paper). Its validation and its checkpoint's `eval` decide by the same field.
    assert DecisionRule.from_config(plus.student.eval.rule) == DecisionRule(4, 0.0, "farthest")
    for v in ("paper", "gpu", "cpu", "smoke"):
        assert DecisionRule.from_config(pusht_s2l.get_config(v).student.eval.rule) == DecisionRule()
    # the variants beyond the paper declare it: cpu's departures are of scale, cpu_plus's also of method
    kinds_of = lambda c: {d["kind"] for d in c.deviations}
    assert kinds_of(cpu) == {"scale"} and kinds_of(plus) == {"scale", "method"}
    assert {d["field"] for d in plus.deviations if d["kind"] == "method"} >= {
        "student.init_from_teacher", "student.eval.rule", "student.data.add_run_demos",
    }  # fmt: skip
    assert pusht_s2l.get_config("smoke").deviations == ()
    # the RoboMimic CPU pipelines keep the MLP teacher
    assert lift_s2l.get_config("cpu").teacher.model.kind == "mlp"
    with pytest.raises(ValueError, match="unknown variant"):
        pusht_s2l.get_config("cpu_large")
    with pytest.raises(ValueError, match="unknown variant"):
        pusht_s2l.get_config("cpu_unet")


def test_sweep_of_a_field_the_student_lacks_names_it(monkeypatch):
    monkeypatch.setitem(pusht_sweep.SWEEPS, "width", ("model.width", (128, 256)))
    with pytest.raises(
        ValueError, match=r"student.model.width, which the student \(unet\) config of variant 'cpu'"
    ):
        pusht_sweep.get_config("width,cpu")
    assert pusht_sweep.get_config("width,smoke").sweep.field == "model.width"  # the MLP student has it


def test_sweep_seeds_are_read_and_refused_for_the_seed_sweep_or_a_repeat():
    c = pusht_sweep.get_config("context,cpu")
    assert training_seeds(c) == ()
    c.sweep.seeds = (2, 0)
    assert training_seeds(c) == (2, 0)
    c.sweep.seeds = (1, 1)
    with pytest.raises(ValueError, match=r"sweep\.seeds repeats a seed: \(1, 1\)"):
        training_seeds(c)
    c = pusht_sweep.get_config("seed,cpu")
    c.sweep.seeds = (0, 1)
    with pytest.raises(ValueError, match=r"sweep\.seeds with the seed sweep"):
        training_seeds(c)


def test_every_sweep_names_a_field_of_the_main_job():
    for name, (field, values) in pusht_sweep.SWEEPS.items():
        c = pusht_sweep.get_config(f"{name},cpu")
        assert c.sweep.field == field  # the U-Net students' horizons: the test below
        assert name == "horizon" or tuple(c.sweep.grid) == values
    # the grids hold the main job's own values, so a sweep's students sit beside the run's
    c = pusht_sweep.get_config("seed,cpu")
    assert c.student.train.seed in c.sweep.grid
    for variant in ("paper", "gpu", "cpu_plus"):  # the paper's 1e-4, at which cpu_plus fine-tunes
        c = pusht_sweep.get_config(f"lr,{variant}")
        assert c.student.train.lr in c.sweep.grid
    c = pusht_sweep.get_config("collect_steps,cpu")
    assert (c.collect.sampler.method, c.collect.sampler.num_steps) == ("ddim", 10) and 10 in c.sweep.grid
    c = pusht_sweep.get_config("mode_coef,cpu")
    assert c.collect.rule.mode_coef in c.sweep.grid


def test_horizon_sweep_of_a_unet_student_keeps_horizons_it_can_take():
    assert tuple(pusht_sweep.get_config("horizon,smoke").sweep.grid) == (1, 2, 4, 8)  # an MLP student
    for variant in ("paper", "gpu", "cpu", "cpu_plus"):
        grid = tuple(pusht_sweep.get_config(f"horizon,{variant}").sweep.grid)
        assert grid == (4, 8, 16)


def test_config_changes_names_changed_fields_only():
    from s2l_jax.pipeline.lineage import config_changes
    from s2l_jax.pipeline.stages import RERUN_FREE

    recorded = {"train": {"lr": 1e-4, "steps_per_call": 10, "seed": 0}, "eval": {"num_episodes": 100},
                "data": {"path": "a.zarr", "min_score": 0.0}, "run_dir": "runs/a"}  # fmt: skip
    current = {"train": {"lr": 3e-4, "steps_per_call": 50, "seed": 0}, "eval": {"num_episodes": 5},
               "data": {"path": "b.zarr", "min_score": 0.3, "new_field": 1}, "run_dir": "runs/b"}  # fmt: skip
    assert config_changes(recorded, current, RERUN_FREE) == ["data.min_score", "train.lr"]
    assert config_changes(recorded, recorded, RERUN_FREE) == []
    assert config_changes({"policy": {"context": 8}}, {}, RERUN_FREE) == ["policy"]
    assert config_changes(recorded, current)[:3] == ["data.min_score", "data.path", "eval.num_episodes"]


def test_student_decision_rule_carries_the_pick():
    # the pipeline reads the student's rule from student.eval.rule (`DecisionRule.from_config`)
    rule = ml_collections.ConfigDict(
        {"num_candidates": 4, "mode_coef": 0.0, "pick": "farthest", "n_modes": 3}
    )
    assert DecisionRule.from_config(rule).info() == {
        "num_candidates": 4,
        "mode_coef": 0.0,
        "pick": "farthest",
    }
    rule.pick = "density"
    assert DecisionRule.from_config(rule).info() == {"num_candidates": 4, "mode_coef": 0.0}
    rule.num_candidates = 1
    assert DecisionRule.from_config(rule).info() is None  # one draw per decision
    rule.pick = "farthest"  # a pick among candidates without candidates is refused
    with pytest.raises(ValueError, match="needs num_candidates > 1"):
        DecisionRule.from_config(rule)
    # ... by the pipeline before any stage runs, naming the field
    c = pusht_s2l.get_config("smoke")
    c.student.eval.rule.pick = "farthest"
    with pytest.raises(ValueError, match=r"student\.eval\.rule / sampler: .*needs num_candidates > 1"):
        check_pipeline_config(c)
    c = pusht_s2l.get_config("smoke")
    c.collect.sampler.method = "nope"
    with pytest.raises(ValueError, match=r"collect\.rule / sampler: unknown sampler method 'nope'"):
        check_pipeline_config(c)
