"""benchmarks/teacher_inference.py: its settings parse strictly, and masked_context hides the context."""

import importlib.util
from pathlib import Path

import jax
import numpy as np
import pytest

from experiments.configs import pusht_s2l, pusht_teacher
from s2l_jax.data.normalizer import min_max
from s2l_jax.eval.rollout import make_act_fn, mode_seeking_decision_fn
from s2l_jax.policies.diffusion_policy import make_policy

_spec = importlib.util.spec_from_file_location(
    "teacher_inference", Path(__file__).parents[1] / "benchmarks" / "teacher_inference.py"
)
ti = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ti)

OBS_NORM = min_max(np.stack([np.zeros(20), np.full(20, 512.0)]))
ACT_NORM = min_max(np.stack([np.zeros(2), np.full(2, 512.0)]))


def _tiny(student: bool):
    c = pusht_teacher.get_config("cpu")
    c.model.down_dims, c.model.diffusion_step_embed_dim = (8, 16), 8
    c.diffusion.num_inference_steps = 3
    if student:
        c = pusht_s2l.student_from(c)
        c.policy.horizon = 4
    policy = make_policy(c, OBS_NORM, ACT_NORM)
    return policy, policy.init_params(jax.random.key(0))


def test_settings_parse_and_reject_unknown_keys():
    assert ti.parse_setting("nact=4,masked_context=1") == {"nact": 4, "masked_context": 1}
    with pytest.raises(ValueError, match="bad setting 'context=0'"):
        ti.parse_setting("context=0")
    assert ti.parse_setting("candidates=16,d=1.0") == {"candidates": 16, "d": 1.0}
    with pytest.raises(ValueError, match="d is the mode coefficient"):
        ti.parse_setting("mjx=1,d=1.0")
    with pytest.raises(ValueError, match="fixed_noise runs on pymunk"):
        ti.parse_setting("mjx=1,fixed_noise=1")


def test_mode_seeking_decision_of_a_student_sees_its_context():
    policy, params = _tiny(student=True)
    rng = np.random.default_rng(1)
    obs = rng.uniform(0, 512, (3, 2, 20)).astype(np.float32)
    ctx = rng.uniform(0, 512, (3, 8, 2)).astype(np.float32)
    ones, zeros = np.ones((3, 8), bool), np.zeros((3, 8), bool)
    decide = jax.jit(mode_seeking_decision_fn(policy, params, num_candidates=4, mode_coef=0.5))
    key = jax.random.key(2)
    seen, unseen = np.asarray(decide(obs, ctx, ones, key)), np.asarray(decide(obs, ctx, zeros, key))
    assert seen.shape == (3, 1, 2)
    assert np.abs(seen - unseen).max() > 1e-3


def test_masked_context_is_the_policy_with_an_all_zero_mask():
    policy, params = _tiny(student=True)
    rng = np.random.default_rng(0)
    obs = rng.uniform(0, 512, (3, 2, 20)).astype(np.float32)
    ctx = rng.uniform(0, 512, (3, 8, 2)).astype(np.float32)
    ones, zeros = np.ones((3, 8), np.float32), np.zeros((3, 8), np.float32)
    key = jax.random.key(5)
    plain = make_act_fn(policy, params)
    masked = ti.masked_context_act_fn(policy, params)
    np.testing.assert_array_equal(masked(obs, ctx, ones, key), plain(obs, ctx, zeros, key))
    # the random-init context rows are not zero, so seeing the context changes the decision
    assert np.abs(plain(obs, ctx, ones, key) - plain(obs, ctx, zeros, key)).max() > 1e-3


def test_masked_context_needs_a_student():
    policy, params = _tiny(student=False)
    with pytest.raises(ValueError, match="needs a policy with an action context"):
        ti.masked_context_act_fn(policy, params)
