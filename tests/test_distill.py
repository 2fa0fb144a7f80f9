"""Teacher collection, context student training data, and the end-to-end smoke pipeline."""

import json
import shutil

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from experiments.configs import can_s2l, lift_s2l, pusht_s2l, pusht_sweep, pusht_teacher
from s2l_jax.data.normalizer import min_max
from s2l_jax.data.replay_store import load_replay
from s2l_jax.data.training_set import build_training_set
from s2l_jax.distill.collect import collect_batch, make_propose_and_select
from s2l_jax.distill.pipeline import _eval_stage, collect_stage, format_timing, run_pipeline, stage_history
from s2l_jax.distill.sweep import apply_sweep_value, run_student_sweep, training_seeds
from s2l_jax.eval import metrics
from s2l_jax.eval.machine import StageClock
from s2l_jax.policies.diffusion_policy import make_policy
from s2l_jax.train.checkpoint import load_policy, saved_step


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
    cfg = {
        "num_candidates": 16,
        "n_modes": 3,
        "mode_coef": 0.5,
        "stall_patience": 3,
        "store_candidates": True,
    }
    cfg.update(kw)
    return ml_collections.ConfigDict(cfg)


def test_collected_episode_fields_and_stall_rule():
    policy, params = _tiny_policy()
    cfg = _collect_cfg()
    propose = make_propose_and_select(policy, params, 16, 3, 2, "ddim")
    eps = collect_batch(propose, policy, np.array([100000, 100001]), jax.random.key(0), cfg, "pusht")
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


def test_smoke_pipeline_end_to_end(tmp_path):
    c = pusht_s2l.get_config("smoke")
    c.run_dir = str(tmp_path / "run")
    report = run_pipeline(c, log=lambda *_: None)
    for name in ("teacher", "student"):
        levels = [r["noise"]["level"] for r in report["eval"][name]]
        assert 0.0 in levels and 1.0 in levels
        # each result names the train state it evaluated (the report's row label uses its step)
        restored = saved_step(tmp_path / "run" / name / "ckpt")
        assert restored["step"] > 0 and all(r["checkpoint"] == restored for r in report["eval"][name])
    saved = json.loads((tmp_path / "run" / "report.json").read_text())
    assert saved["rollouts"]["num_episodes"] == 4
    # every stage's wall and CPU seconds, and the machine they were measured on
    stages = {"demos", "teacher", "eval", "collect", "student"}
    assert set(saved["seconds"]) == stages and set(saved["cpu_seconds"]) == stages
    assert saved["cpu_seconds"]["teacher"] > 0 and saved["seconds"]["teacher"] > 0
    assert saved["machine"]["backend"] == jax.default_backend() and saved["machine"]["cores"] >= 1
    assert format_timing(saved).startswith("stages: demos ")
    assert format_timing(saved) in (tmp_path / "run" / "report.md").read_text()
    assert (tmp_path / "run" / "report.png").exists()
    # student - teacher, paired on the same seeds: with every seed shared, the difference of the means
    paired = {(g["policy"], g["noise"]["level"], g["context_source"]): g for g in saved["paired"]}
    for r in report["eval"]["student"]:
        t = next(x for x in report["eval"]["teacher"] if x["noise"] == r["noise"])
        g = paired[("student", r["noise"]["level"], r["context_source"])]
        assert g["n"] == r["n_episodes"] and g["gap"] == pytest.approx(r["mean_score"] - t["mean_score"])
    assert "| policy − teacher |" in (tmp_path / "run" / "report.md").read_text()
    # a re-run finds every stage cached and gives the same numbers
    again = run_pipeline(c, log=lambda *_: None)
    assert again["table"] == report["table"]
    # ... and keeps the first invocation's stage times next to its own (~0 s for the cached stages)
    resaved = json.loads((tmp_path / "run" / "report.json").read_text())
    first, second = resaved["invocations"]
    assert first["seconds"] == saved["seconds"] and second["seconds"] == resaved["seconds"]
    assert resaved["stage_seconds"]["teacher"] == pytest.approx(
        saved["seconds"]["teacher"] + resaved["seconds"]["teacher"]
    )
    assert resaved["seconds"]["teacher"] < saved["seconds"]["teacher"]
    # ... but not a stage trained with other settings: that is refused, naming the fields
    changed = pusht_s2l.get_config("smoke")
    changed.run_dir, changed.student.train.lr = c.run_dir, 3 * c.student.train.lr
    with pytest.raises(
        ValueError, match=r"run/student holds a run trained with other settings \(train\.lr differ\)"
    ):
        run_pipeline(changed, log=lambda *_: None)
    # nor teacher rollouts collected with other settings, nor a student trained on other rollouts
    changed = pusht_s2l.get_config("smoke")
    changed.run_dir, changed.collect.mode_coef = c.run_dir, 1.0
    refused = r"run/rollouts holds teacher rollouts made from other inputs \(collect\.mode_coef differ\)"
    with pytest.raises(ValueError, match=refused):
        run_pipeline(changed, log=lambda *_: None)
    shutil.copytree(tmp_path / "run", tmp_path / "run3", ignore=shutil.ignore_patterns("rollouts"))
    changed.run_dir = str(tmp_path / "run3")
    refused = r"run3/student holds a policy trained on data made from other inputs \(data\.collect\.mode_coef"
    with pytest.raises(ValueError, match=refused):
        run_pipeline(changed, log=lambda *_: None)
    assert load_replay(tmp_path / "run3" / "rollouts" / "rollouts.zarr").num_episodes == 4  # recollected
    # a given teacher checkpoint (as `import_dp` writes) replaces teacher training
    c2 = pusht_s2l.get_config("smoke")
    c2.run_dir = str(tmp_path / "run2")
    c2.teacher.checkpoint = str(tmp_path / "run" / "teacher" / "ckpt")
    other = run_pipeline(c2, log=lambda *_: None)
    assert not (tmp_path / "run2" / "teacher").exists()
    assert [r["mean_score"] for r in other["eval"]["teacher"]] == [
        r["mean_score"] for r in report["eval"]["teacher"]
    ]
    # a student sweep reuses run/'s rollouts: one trained and evaluated student per value
    # and decides as the pipeline's student does (eval.student_candidates, eval.student_mode_coef)
    sw = pusht_sweep.get_config("context_noise,smoke")
    sw.run_dir, sw.sweep.grid, sw.sweep.num_steps = str(tmp_path / "run"), (0.0, 0.3), 20
    sw.eval.student_candidates, sw.eval.student_mode_coef = 3, -0.5
    sw.sweep.seeds = (0, 2)  # each value trains with both seeds, the student's own (0) in its folder
    out = run_student_sweep(sw, log=lambda *_: None)
    assert list(out["runs"]) == ["0.0", "0.3"]
    saved = json.loads((tmp_path / "run" / "sweep_policy.context_noise" / "sweep.json").read_text())
    teacher_static = report["eval"]["teacher"][0]
    for r in saved["runs"].values():
        assert r["train"]["steps"] == 20
        assert [e["noise"]["level"] for e in r["eval"] if e["context_source"] == "commanded"] == [0.0, 1.0]
        assert [e["selection"] for e in r["eval"]] == [{"num_candidates": 3, "mode_coef": -0.5}] * 3
        assert list(r["seeds"]) == ["0", "2"] and r["eval"] == r["seeds"]["0"]["eval"]
        # each seed's student is paired with the run's teacher; the seed mean averages both seeds
        s0, s2 = (r["seeds"][k] for k in ("0", "2"))
        gap0 = metrics.paired_gap(s0["eval"][0], teacher_static)[0]
        assert s0["paired"][0]["noise"]["level"] == 0.0 and s0["paired"][0]["gap"] == pytest.approx(gap0)
        mean = r["seed_mean"][0]
        assert mean["seed_scores"] == [s0["eval"][0]["mean_score"], s2["eval"][0]["mean_score"]]
        assert mean["mean_score"] == pytest.approx(np.mean(mean["seed_scores"]))
        assert mean["gap"] == pytest.approx((s0["paired"][0]["gap"] + s2["paired"][0]["gap"]) / 2)
    # an evaluation from other seeds (eval.seed_start, e.g. the validation seeds) is its own file
    ev = ml_collections.ConfigDict(sw.eval.to_dict())
    ev.seed_start, ev.noise_levels = 200_000, (0.0,)
    val = _eval_stage(
        "teacher", tmp_path / "run" / "teacher" / "ckpt", ev, "pusht", tmp_path / "run" / "eval", print
    )
    assert val[0]["seeds"] == [200_000, 200_001, 200_002] and teacher_static["seeds"][0] != 200_000
    assert (tmp_path / "run" / "eval" / "teacher_bid0_commanded_from200000.json").exists()
    assert (
        json.loads((tmp_path / "run" / "eval" / "teacher_bid0_commanded.json").read_text())["seeds"]
        == (teacher_static["seeds"])
    )
    seed2 = tmp_path / "run" / "sweep_policy.context_noise" / "0.3" / "seed2" / "student" / "ckpt"
    assert load_policy(seed2)[2].train.seed == 2
    assert "| 0.3 | mean of 2 | none 0 | commanded |" in (seed2.parents[3] / "sweep.md").read_text()
    # the same sweep on the validation seeds: the trained students are reused, evaluated on those seeds
    # into files of their own, and paired with the teacher's evaluation there
    sw.eval.seed_start, sw.eval.noise_levels, sw.sweep.seeds = 200_000, (0.0,), ()
    val = run_student_sweep(sw, log=lambda *_: None)["runs"]["0.3"]
    assert val["eval"][0]["seeds"] == [200_000, 200_001, 200_002] and val["paired"][0]["n"] == 3
    assert val["train"]["steps"] == 20 and "seeds" not in val
    swept = seed2.parents[3]
    assert json.loads((swept / "sweep_from200000.json").read_text())["seed_start"] == 200_000
    assert json.loads((swept / "sweep.json").read_text())["runs"]["0.3"]["seeds"]  # the test seeds' sweep
    ckpt = tmp_path / "run" / "sweep_policy.context_noise" / "0.3" / "student" / "ckpt"
    assert load_policy(ckpt)[0].spec.context_noise == 0.3
    assert (tmp_path / "run" / "sweep_policy.context_noise" / "sweep.png").exists()
    # a student sweep whose base config would have collected the rollouts otherwise is refused at once
    sw = pusht_sweep.get_config("seed,smoke")
    sw.run_dir, sw.collect.num_steps = str(tmp_path / "run"), 7
    with pytest.raises(ValueError, match=r"collected with other settings .*\(collect\.num_steps differ\)"):
        run_student_sweep(sw, log=lambda *_: None)
    assert not (tmp_path / "run" / "sweep_train.seed").exists()
    # a collection sweep (Fig. 3b's d): the run's own d reuses its rollouts, another d collects its own
    sw = pusht_sweep.get_config("mode_coef,smoke")
    sw.run_dir, sw.sweep.grid, sw.sweep.num_steps = str(tmp_path / "run"), (0.5, 1.0), 20
    out = run_student_sweep(sw, log=lambda *_: None)
    swept = tmp_path / "run" / "sweep_collect.mode_coef"
    assert not (swept / "0.5" / "rollouts").exists()
    assert out["runs"]["0.5"]["rollouts"] == json.loads(
        (tmp_path / "run" / "rollouts" / "summary.json").read_text()
    )
    assert out["runs"]["1.0"]["rollouts"]["num_episodes"] == 4
    for d, store in (("0.5", tmp_path / "run" / "rollouts"), ("1.0", swept / "1.0" / "rollouts")):
        assert load_policy(swept / d / "student" / "ckpt")[2].data.path == str(store / "rollouts.zarr")
    assert (swept / "sweep_values.png").exists() and "teacher rollouts" in (swept / "sweep.md").read_text()
    # more rollouts of the same collection start from a copy of the run's, and equal a fresh collection
    sw = pusht_sweep.get_config("rollouts,smoke")
    sw.run_dir, sw.sweep.grid, sw.sweep.num_steps = str(tmp_path / "run"), (8,), 20
    logged = []
    out = run_student_sweep(sw, log=logged.append)
    run_rollouts = tmp_path / "run" / "rollouts"
    assert f"sweep collect.num_episodes=8: starting from a copy of the rollouts in {run_rollouts}" in logged
    assert out["runs"]["8"]["rollouts"]["num_episodes"] == 8
    record = tmp_path / "run" / "sweep_collect.num_episodes" / "8" / "rollouts" / "collect.json"
    assert json.loads(record.read_text())["num_episodes"] == 8  # what a later, larger value may start from
    more = ml_collections.ConfigDict(sw.collect.to_dict())
    more.num_episodes = 8
    collect_stage(sw, more, tmp_path / "fresh")
    grown = load_replay(tmp_path / "run" / "sweep_collect.num_episodes" / "8" / "rollouts" / "rollouts.zarr")
    fresh = load_replay(tmp_path / "fresh" / "rollouts.zarr")
    assert grown.meta_values("seed") == fresh.meta_values("seed")
    np.testing.assert_array_equal(grown.data["obs"], fresh.data["obs"])
    run_store = load_replay(tmp_path / "run" / "rollouts" / "rollouts.zarr")
    np.testing.assert_array_equal(grown.data["obs"][: run_store.num_steps], run_store.data["obs"])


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
    # the CPU main job distils the CPU U-Net teacher into a U-Net student; cpu_mlp keeps the former MLPs
    kinds = {v: (pusht_s2l.get_config(v).teacher.model.kind, pusht_s2l.get_config(v).student.model.kind)
             for v in pusht_s2l.VARIANTS}  # fmt: skip
    assert kinds == {
        "cpu": ("unet", "unet"),
        "cpu_mlp": ("mlp", "mlp"),
        "cpu_unet": ("unet", "unet"),
        "gpu": ("unet", "unet"),
        "smoke": ("mlp", "mlp"),
    }
    assert pusht_teacher.get_config("cpu").model.down_dims == (32, 64, 128)
    main, long = pusht_s2l.get_config("cpu"), pusht_s2l.get_config("cpu_unet")
    # the main job's student is warm-started from its teacher, so it predicts the teacher's window
    assert (main.student.policy.horizon, main.student.policy.action_offset) == (16, 1)
    assert main.student.init_from_teacher and not long.student.init_from_teacher
    assert long.student.policy.horizon == 4
    assert (main.teacher.train.num_steps, long.teacher.train.num_steps) == (4000, 8000)
    assert main.teacher.eval.val_episodes == 0 and long.teacher.eval.val_episodes == 20
    assert main.student.eval.val_episodes == 20  # the student still validates (two checkpoints to choose)
    assert (main.student.train.num_steps, main.student.train.eval_every) == (1000, 500)
    assert (main.student.diffusion.sampler, main.student.diffusion.num_inference_steps) == ("ddim", 3)
    assert (long.student.diffusion.sampler, long.student.diffusion.num_inference_steps) == ("ddpm", 100)
    # the main job's student picks among 4 draws, favouring the sparser; the others draw once (the paper)
    assert (main.eval.student_candidates, main.eval.student_mode_coef) == (4, 0.0)
    assert main.eval.student_pick == "farthest" and long.eval.student_pick == "density"
    assert long.eval.student_candidates == 0 and pusht_s2l.get_config("gpu").eval.student_candidates == 0
    # ... and validates (picks its best checkpoint) deciding the same way, also after an override
    assert (main.student.eval.val_candidates, main.student.eval.val_mode_coef) == (4, 0.0)
    assert main.student.eval.val_pick == "farthest"
    # ... and its checkpoint records the rule, so `eval` of it decides as the pipeline did
    assert (main.student.eval.num_candidates, main.student.eval.mode_coef) == (4, 0.0)
    assert main.student.eval.pick == "farthest"
    main.eval.student_candidates = 0
    assert main.student.eval.val_candidates == 0 and long.student.eval.val_candidates == 0
    assert main.student.eval.num_candidates == 0
    # the RoboMimic CPU pipelines keep the MLP teacher
    assert lift_s2l.get_config("cpu").teacher.model.kind == "mlp"
    # ... and their cpu_unet variant takes the main job's U-Nets, with DDIM-10 candidates in collection
    unet = can_s2l.get_config("cpu_unet")
    assert (unet.teacher.model.kind, unet.student.model.kind) == ("unet", "unet")
    assert unet.teacher.model.down_dims == (32, 64, 128) and unet.teacher.train.num_steps == 6000
    assert (unet.collect.method, unet.collect.num_steps, unet.student.policy.horizon) == ("ddim", 10, 16)
    assert unet.student.init_from_teacher and unet.student.policy.action_offset == 1
    assert (unet.student.train.lr, unet.student.train.num_steps) == (1e-4, 3000)
    assert unet.demos.num_episodes == 100 and unet.task == "can"
    with pytest.raises(ValueError, match="unknown variant"):
        pusht_s2l.get_config("cpu_large")


def test_sweep_of_a_field_the_student_lacks_names_it():
    with pytest.raises(
        ValueError, match=r"student.model.width, which the student \(unet\) config .* try width,cpu_mlp"
    ):
        pusht_sweep.get_config("width,cpu")
    assert pusht_sweep.get_config("width,cpu_mlp").sweep.field == "model.width"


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
        c = pusht_sweep.get_config(f"{name},{'cpu_mlp' if name == 'width' else 'cpu'}")
        assert c.sweep.field == field  # the U-Net students' horizons: the test below
        assert name == "horizon" or tuple(c.sweep.grid) == values
    # the grids hold the main job's own values, so a sweep's students sit beside the run's
    c = pusht_sweep.get_config("seed,cpu")
    assert c.student.train.seed in c.sweep.grid
    c = pusht_sweep.get_config("lr,cpu")
    assert c.student.train.lr in c.sweep.grid
    c = pusht_sweep.get_config("collect_steps,cpu")
    assert (c.collect.method, c.collect.num_steps) == ("ddim", 10) and 10 in c.sweep.grid


def test_horizon_sweep_of_a_unet_student_keeps_horizons_it_can_take():
    assert tuple(pusht_sweep.get_config("horizon,cpu_mlp").sweep.grid) == (1, 2, 4, 8)
    for variant in ("cpu", "gpu"):
        grid = tuple(pusht_sweep.get_config(f"horizon,{variant}").sweep.grid)
        assert grid == (4, 8, 16)


def test_config_changes_names_changed_fields_only():
    from s2l_jax.distill.lineage import config_changes
    from s2l_jax.distill.pipeline import RERUN_FREE

    recorded = {"train": {"lr": 1e-4, "steps_per_call": 10, "seed": 0}, "eval": {"num_episodes": 100},
                "data": {"path": "a.zarr", "min_score": 0.0}, "run_dir": "runs/a"}  # fmt: skip
    current = {"train": {"lr": 3e-4, "steps_per_call": 50, "seed": 0}, "eval": {"num_episodes": 5},
               "data": {"path": "b.zarr", "min_score": 0.3, "new_field": 1}, "run_dir": "runs/b"}  # fmt: skip
    assert config_changes(recorded, current, RERUN_FREE) == ["data.min_score", "train.lr"]
    assert config_changes(recorded, recorded, RERUN_FREE) == []
    assert config_changes({"policy": {"context": 8}}, {}, RERUN_FREE) == ["policy"]
    assert config_changes(recorded, current)[:3] == ["data.min_score", "data.path", "eval.num_episodes"]


def test_student_decision_rule_carries_the_pick():
    import ml_collections

    from s2l_jax.distill.pipeline import student_decision_rule

    ev = ml_collections.ConfigDict(
        {"student_candidates": 4, "student_mode_coef": 0.0, "student_pick": "farthest"}
    )
    assert student_decision_rule(ev) == {"num_candidates": 4, "mode_coef": 0.0, "pick": "farthest"}
    ev.student_pick = "density"
    assert student_decision_rule(ev) == {"num_candidates": 4, "mode_coef": 0.0}
    ev.student_candidates = 0
    assert student_decision_rule(ev) == {}
    ev.student_pick = "farthest"  # a pick among candidates without candidates is refused
    with pytest.raises(ValueError, match="needs num_candidates > 1"):
        student_decision_rule(ev)
