"""Warm start: the student initialized from its teacher computes what the teacher did until trained; the
student's other inputs from the run (its expert demos)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.configs import pusht_s2l, pusht_teacher
from s2l_jax.data.normalizer import min_max
from s2l_jax.pipeline.stages import add_run_demos, teacher_checkpoint, warm_start_from_teacher
from s2l_jax.policies.diffusion_policy import make_policy
from s2l_jax.train.checkpoint import load_policy
from s2l_jax.train.loop import train_and_evaluate
from s2l_jax.train.warm_start import graft_params

OBS_NORM = min_max(np.stack([np.zeros(20), np.full(20, 512.0)]))
ACT_NORM = min_max(np.stack([np.zeros(2), np.full(2, 512.0)]))


def _tiny_unet_teacher():
    c = pusht_teacher.get_config("cpu")
    c.model.down_dims, c.model.diffusion_step_embed_dim = (8, 16), 8
    return c


def _student_of(teacher_cfg, horizon: int):
    s = pusht_s2l.student_from(teacher_cfg)
    s.policy.horizon = horizon
    return s


def _smoke_student_of(teacher_cfg):
    """The student of the smoke teacher, trained on the teacher's schedule (40 steps, a checkpoint every 20)
    rather than the paper's 300 epochs."""
    s = pusht_s2l.student_from(teacher_cfg)
    s.train.num_epochs = 0
    s.train.eval_every, s.train.ckpt_every = teacher_cfg.train.eval_every, teacher_cfg.train.ckpt_every
    return s


@pytest.mark.parametrize("horizon", [pytest.param(h, marks=pytest.mark.slow) for h in (16, 4)])  # ~30 s each
def test_grafted_unet_student_computes_the_teachers_noise_prediction(horizon):
    tc = _tiny_unet_teacher()
    teacher = make_policy(tc, OBS_NORM, ACT_NORM)
    t_params = teacher.init_params(jax.random.key(0))
    student = make_policy(_student_of(tc, horizon), OBS_NORM, ACT_NORM)
    s_init = student.init_params(jax.random.key(1))
    params, counts = graft_params(s_init, t_params)
    # one FiLM cond encoder per residual block grows by the context (8 × (2 + 1) inputs), the rest is copied
    n_blocks = 2 * 2 + 2 + 2 * 1
    assert counts["grown"] == n_blocks
    assert counts["copied"] == len(jax.tree.leaves(s_init)) - n_blocks
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.normal(size=(3, horizon, 2)), jnp.float32)
    t = jnp.asarray([0, 17, 99])
    obs_cond = jnp.asarray(rng.normal(size=(3, 40)), jnp.float32)
    ctx_cond = jnp.asarray(rng.normal(size=(3, 24)), jnp.float32)  # any context: its rows are zero
    want = teacher.model.apply({"params": t_params}, x, t, obs_cond)
    got = student.model.apply({"params": params}, x, t, jnp.concatenate([obs_cond, ctx_cond], -1))
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-6)
    fresh = student.model.apply({"params": s_init}, x, t, jnp.concatenate([obs_cond, ctx_cond], -1))
    assert float(jnp.abs(fresh - want).max()) > 1e-2  # the check above is not trivially true


def test_graft_names_a_parameter_it_cannot_carry():
    tc = pusht_teacher.get_config("smoke")  # an MLP over the flattened 16-action chunk
    teacher = make_policy(tc, OBS_NORM, ACT_NORM)
    student = make_policy(_student_of(tc, 1), OBS_NORM, ACT_NORM)
    with pytest.raises(ValueError, match=r"input/kernel has shape \(96, 64\)"):
        graft_params(student.init_params(jax.random.key(0)), teacher.init_params(jax.random.key(1)))
    unet = make_policy(_tiny_unet_teacher(), OBS_NORM, ACT_NORM)
    with pytest.raises(ValueError, match="has no parameters"):
        graft_params(
            jax.eval_shape(unet.init_params, jax.random.key(0)), teacher.init_params(jax.random.key(1))
        )


@pytest.fixture(scope="module")
def smoke_teacher(tmp_path_factory):
    """(config, checkpoint folder) of the smoke teacher trained on the circle demos, once per module."""
    from conftest import write_circle_demos

    tmp = tmp_path_factory.mktemp("warm_start")
    tc = pusht_teacher.get_config("smoke")
    tc.data.path, tc.eval.val_episodes = write_circle_demos(tmp / "demos.zarr"), 0
    train_and_evaluate(tc, tmp / "teacher")
    return tc, tmp / "teacher" / "ckpt"


def test_training_from_init_from_starts_at_the_checkpoint(smoke_teacher, tmp_path):
    tc, teacher_ckpt = smoke_teacher
    sc = _smoke_student_of(tc)
    sc.policy.horizon, sc.policy.n_action_steps = 16, 1  # same flattened chunk as the MLP teacher
    sc.init_from = str(teacher_ckpt)
    sc.train.lr = 0.0  # no update: the student's EMA params must be the teacher's, grown by zero rows
    summary = train_and_evaluate(sc, tmp_path / "student")
    assert summary["warm_start"]["grown"] > 0
    teacher, t_params, _ = load_policy(teacher_ckpt, which="latest")
    student, s_params, _ = load_policy(tmp_path / "student" / "ckpt", which="latest")
    np.testing.assert_array_equal(student.action_norm.scale, teacher.action_norm.scale)
    grown = 0
    for t_leaf, s_leaf in zip(jax.tree.leaves(t_params), jax.tree.leaves(s_params), strict=True):
        t_leaf, s_leaf = np.asarray(t_leaf), np.asarray(s_leaf)
        n = t_leaf.shape[0]
        np.testing.assert_allclose(s_leaf[:n], t_leaf, rtol=1e-6)
        if s_leaf.shape != t_leaf.shape:  # the condition's new context rows
            grown += 1
            np.testing.assert_array_equal(s_leaf[n:], 0.0)
    assert grown == summary["warm_start"]["grown"]
    sc.init_from = str(tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train_and_evaluate(sc, tmp_path / "student2")


def test_trainable_new_trains_only_the_grown_rows(smoke_teacher, tmp_path):
    tc, teacher_ckpt = smoke_teacher
    sc = _smoke_student_of(tc)
    sc.policy.horizon, sc.policy.n_action_steps = 16, 1
    sc.init_from = str(teacher_ckpt)
    sc.train.lr, sc.train.warmup_steps, sc.train.weight_decay = 1e-2, 0, 0.1
    sc.train.trainable = "new"
    summary = train_and_evaluate(sc, tmp_path / "student")
    assert summary["trainable"] == "new"
    _, t_params, _ = load_policy(teacher_ckpt, which="latest")
    _, s_params, _ = load_policy(tmp_path / "student" / "ckpt", which="latest")
    moved = 0
    for t_leaf, s_leaf in zip(jax.tree.leaves(t_params), jax.tree.leaves(s_params), strict=True):
        t_leaf, s_leaf = np.asarray(t_leaf), np.asarray(s_leaf)
        n = t_leaf.shape[0]
        # carried-over weights are frozen (weight decay included: at lr 1e-2 it alone would shrink them by
        # ~2% in 40 steps); the EMA of a frozen w is decay·w + (1 − decay)·w, w up to float rounding ...
        np.testing.assert_allclose(s_leaf[:n], t_leaf, rtol=1e-6, atol=0)
        if s_leaf.shape != t_leaf.shape:  # ... while the new context rows leave zero
            moved += int(np.abs(s_leaf[n:]).max() > 1e-4)
    assert moved == summary["warm_start"]["grown"] > 0
    sc.init_from = ""
    with pytest.raises(ValueError, match="trainable='new'"):
        train_and_evaluate(sc, tmp_path / "cold")
    sc.init_from, sc.train.trainable = str(teacher_ckpt), "some"
    with pytest.raises(ValueError, match="valid"):
        train_and_evaluate(sc, tmp_path / "bad")


def test_pipeline_points_a_warm_student_at_its_teacher(tmp_path):
    c = pusht_s2l.get_config("cpu_plus")
    c.run_dir = str(tmp_path / "run")
    warm_start_from_teacher(c.student, teacher_checkpoint(c))
    assert c.student.init_from == str(tmp_path / "run" / "teacher" / "ckpt")
    c.teacher.checkpoint = str(tmp_path / "imported")  # e.g. from `import_dp`
    warm_start_from_teacher(c.student, teacher_checkpoint(c))
    assert c.student.init_from == str(tmp_path / "imported")
    cold = pusht_s2l.get_config("cpu")  # the paper's student trains from scratch
    warm_start_from_teacher(cold.student, teacher_checkpoint(cold))
    assert cold.student.init_from == ""


def test_the_cpu_plus_student_adds_the_run_demos_under_any_out(tmp_path):
    c = pusht_s2l.get_config("cpu_plus")
    assert c.student.data.add_run_demos and not pusht_s2l.get_config("gpu").student.data.add_run_demos
    for _ in range(2):  # once, however often it is applied
        add_run_demos(c.student, tmp_path / "other_out")
    assert tuple(c.student.data.extra_paths) == (str(tmp_path / "other_out" / "demos" / "demos.zarr"),)
    off = pusht_s2l.get_config("cpu")
    add_run_demos(off.student, tmp_path)
    assert tuple(off.student.data.extra_paths) == ()
