"""benchmarks/teacher_inference.py: its settings parse strictly, and masked_context hides the context."""

import functools
import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.configs import pusht_s2l, pusht_teacher
from s2l_jax.data.normalizer import min_max
from s2l_jax.policies.decision import DecisionRule, make_act_fn, make_decide
from s2l_jax.policies.diffusion_policy import make_policy

_spec = importlib.util.spec_from_file_location(
    "teacher_inference", Path(__file__).parents[1] / "benchmarks" / "teacher_inference.py"
)
ti = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ti)

OBS_NORM = min_max(np.stack([np.zeros(20), np.full(20, 512.0)]))
ACT_NORM = min_max(np.stack([np.zeros(2), np.full(2, 512.0)]))


def _tiny_policy(student: bool):
    c = pusht_teacher.get_config("cpu")
    c.model.down_dims, c.model.diffusion_step_embed_dim = (8, 16), 8
    c.diffusion.num_inference_steps = 3
    if student:
        c = pusht_s2l.student_from(c)
        c.policy.horizon = 4
    return make_policy(c, OBS_NORM, ACT_NORM)


@functools.cache  # one tiny student for the whole file
def _tiny(student: bool):
    """A tiny policy with random params of its shapes, drawn in NumPy (`init_params`' per-leaf threefry
    compiles for tens of seconds on a small CPU; the values only need to be generic)."""
    policy = _tiny_policy(student)
    shapes = jax.eval_shape(policy.init_params, jax.random.key(0))
    rng = np.random.default_rng(0)
    params = jax.tree.map(lambda s: jnp.asarray(0.2 * rng.standard_normal(s.shape), s.dtype), shapes)
    return policy, params


def _inputs(seed: int, batch: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random (obs, context, all-true mask) in env units for a batch of `batch` student decisions."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(0, 512, (batch, 2, 20)).astype(np.float32)
    ctx = rng.uniform(0, 512, (batch, 8, 2)).astype(np.float32)
    return obs, ctx, np.ones((batch, 8), bool)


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
    decide = jax.jit(make_decide(policy, params, DecisionRule(num_candidates=4, mode_coef=0.5)))
    key = jax.random.key(2)
    seen, unseen = np.asarray(decide(obs, ctx, ones, key)[0]), np.asarray(decide(obs, ctx, zeros, key)[0])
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
    (m_act, m_aux), (p_act, p_aux) = masked(obs, ctx, ones, key), plain(obs, ctx, zeros, key)
    np.testing.assert_array_equal(m_act, p_act)
    np.testing.assert_array_equal(m_aux["window"], p_aux["window"])
    # the random-init context rows are not zero, so seeing the context changes the decision
    assert np.abs(plain(obs, ctx, ones, key)[0] - p_act).max() > 1e-3


def test_masked_context_needs_a_student():
    policy = _tiny_policy(student=False)  # refused before any params are read
    with pytest.raises(ValueError, match="needs a policy with an action context"):
        ti.masked_context_act_fn(policy, None)


def test_farthest_pick_executes_the_candidate_farthest_from_the_agent():
    policy, params = _tiny(student=True)
    obs, ctx, mask = _inputs(3, 5)
    key = jax.random.key(4)
    rule = DecisionRule(num_candidates=6, mode_coef=0.0, pick="farthest")
    decide = jax.jit(make_decide(policy, params, rule, agent_dims=(18, 19)))
    action, aux = decide(obs, ctx, mask, key)
    # the candidates the decision drew: propose_and_pick samples them with the first half of split(key)
    draw = jax.jit(lambda k: policy.predict(params, obs, k, ctx, mask, num_candidates=6))
    cands = np.asarray(draw(jax.random.split(key)[0]))
    first = cands[:, :, policy.spec.action_offset]  # (B, N, A)
    moves = np.linalg.norm(first - obs[:, -1, None, 18:20], axis=-1)
    best = np.argmax(moves, axis=1)
    # (the decision and the draw are compiled apart and may round differently: < 0.01 of the 512-unit range)
    np.testing.assert_allclose(np.asarray(action)[:, 0], first[np.arange(5), best], atol=1e-2)
    np.testing.assert_allclose(np.asarray(aux["window"]), cands[np.arange(5), best], atol=1e-2)
    # the draws differ, so the pick is not simply the first candidate's
    assert np.ptp(moves, axis=1).min() > 1e-3


def test_pick_settings_are_checked_and_recorded():
    policy, params = _tiny(student=True)
    with pytest.raises(ValueError, match="one agent obs dim per action dim"):
        make_decide(policy, params, DecisionRule(4, 0.0, pick="farthest"))
    with pytest.raises(ValueError, match="unknown pick 'nearest'"):
        DecisionRule(4, 0.0, "nearest")
    with pytest.raises(ValueError, match="needs num_candidates > 1"):
        DecisionRule.from_config({"num_candidates": 0, "mode_coef": 0.0, "pick": "farthest"})
    with pytest.raises(ValueError, match="needs num_candidates > 1"):
        DecisionRule(1, 0.0, "farthest")
    # the default pick is left out of the record, so evaluations cached before the option stay valid
    assert DecisionRule(4, -0.5).info() == {"num_candidates": 4, "mode_coef": -0.5}
    assert DecisionRule(4, 0.0, "farthest").info() == {
        "num_candidates": 4,
        "mode_coef": 0.0,
        "pick": "farthest",
    }
    assert DecisionRule().info() is None and DecisionRule.from_config({"num_candidates": 0}).info() is None


def test_act_functions_of_new_params_reuse_one_compilation():
    from s2l_jax.policies import decision

    policy, params = _tiny(student=True)
    obs, ctx, mask = _inputs(6, 3)
    key = jax.random.key(7)
    rule = DecisionRule()  # one draw: what validations of a student decide by
    other = jax.tree.map(lambda p: 1.1 * p, params)  # a later checkpoint of the same run, say
    first = make_act_fn(policy, params, rule)(obs, ctx, mask, key)[0]
    compiled = decision._decide._cache_size()
    later = make_act_fn(policy, other, rule)(obs, ctx, mask, key)[0]
    assert decision._decide._cache_size() == compiled  # no new program for new weights
    assert np.abs(later - first).max() > 1e-3  # and the new weights are the ones used
    # the same decision as the policy's params baked into the program
    baked = jax.jit(make_decide(policy, other, rule))(obs, ctx, mask, key)[0]
    np.testing.assert_allclose(later, np.asarray(baked), atol=1e-3)
