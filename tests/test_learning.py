"""Training learns: a small diffusion policy trained on the toy reach task solves it, an untrained one does not."""

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from s2l_jax.data.training_set import build_training_set, fit_normalizers
from s2l_jax.envs.batched import BatchedEnv
from s2l_jax.envs.toy import ReachEnv, expert_demos
from s2l_jax.policies.decision import DecisionRule, make_act_fn
from s2l_jax.policies.diffusion_policy import make_policy
from s2l_jax.policies.unroll import unroll
from s2l_jax.train.state import init_train_state, make_optimizer, make_train_steps

TEST_SEEDS = np.arange(1000, 1040)


def _config(context: int) -> ml_collections.ConfigDict:
    student = context > 0
    return ml_collections.ConfigDict(
        {
            "policy": {"n_obs_steps": 1, "horizon": 1 if student else 4, "n_action_steps": 1 if student else 2,
                       "action_offset": 0, "context": context, "context_noise": 0.1 if student else 0.0},
            "diffusion": {"num_train_steps": 10, "num_inference_steps": 10},
            "model": {"kind": "mlp", "width": 128, "num_blocks": 2, "step_embed_dim": 32},
            "train": {"lr": 3e-3, "betas": (0.95, 0.999), "weight_decay": 1e-6, "warmup_steps": 50},
        }
    )  # fmt: skip


def _train_and_score(context: int, steps: int, rule: DecisionRule = DecisionRule()) -> tuple[float, float]:
    """(success rate, mean score) of the policy on 50 test seeds after `steps` training steps."""
    obs, actions, ends = expert_demos(range(200))
    config = _config(context)
    obs_norm, action_norm = fit_normalizers(obs, actions)
    policy = make_policy(config, obs_norm, action_norm)
    data = jax.tree.map(
        jnp.asarray, build_training_set(obs, actions, ends, policy.spec, obs_norm, action_norm)
    )
    tx = make_optimizer(config.train, max(steps, 1))
    state = init_train_state(policy.init_params(jax.random.key(0)), tx)
    if steps:
        train_steps = make_train_steps(policy.loss, tx, data, 128, steps)
        state, _ = train_steps(state, jax.random.key(1))
    act = make_act_fn(policy, state.ema_params, rule)
    with BatchedEnv(ReachEnv, len(TEST_SEEDS)) as env:
        out = unroll(env, act, policy.spec, TEST_SEEDS, jax.random.key(2))
    return float(np.mean(out["successes"])), float(np.mean(out["scores"]))


def test_a_chunk_teacher_learns_the_reach_task():
    untrained_success, untrained_score = _train_and_score(context=0, steps=0)
    success, score = _train_and_score(context=0, steps=800)
    # untrained: ~0.1 of episodes end near the goal by chance; trained: ~0.95 (measured)
    assert untrained_success <= 0.3, untrained_success
    assert success >= 0.8, (success, score)
    assert score > untrained_score + 0.05


def test_a_context_student_with_mode_seeking_learns_the_reach_task():
    success, _ = _train_and_score(context=2, steps=800, rule=DecisionRule(num_candidates=4, mode_coef=0.5))
    assert success >= 0.8, success
