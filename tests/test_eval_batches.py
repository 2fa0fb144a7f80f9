"""evaluate_policy in consecutive env batches (`max_envs`) gives the per-episode results of one batch."""

from types import SimpleNamespace

import numpy as np
import pytest

import s2l_jax.eval.run as run
from s2l_jax.envs import NoiseConfig


def _toward_block(policy, params, num_steps=None, method=None):
    """A deterministic stand-in for the sampled policy: 8 steps aimed at the block's position."""

    def act(obs, ctx, mask, key):
        target = obs[:, -1, 2:4] + np.array([0.0, -20.0])
        return np.repeat(target[:, None], 8, axis=1)

    return act


def test_batched_evaluation_equals_one_batch(monkeypatch):
    monkeypatch.setattr(run, "make_act_fn", _toward_block)
    policy = SimpleNamespace(spec=SimpleNamespace(n_obs_steps=2, action_dim=2, context=0))
    whole = run.evaluate_policy(policy, None, "pusht", 5, NoiseConfig(kind="bid", level=1.0))
    split = run.evaluate_policy(policy, None, "pusht", 5, NoiseConfig(kind="bid", level=1.0), max_envs=2)
    assert split["seeds"] == whole["seeds"] == list(range(100000, 100005))
    for k in ("scores", "successes", "lengths", "mean_score", "success_rate", "mean_length"):
        assert split[k] == whole[k], k
    assert max(whole["scores"]) > 0.0  # the episodes did something
    with pytest.raises(ValueError, match="max_envs must be >= 0"):
        run.evaluate_policy(policy, None, "pusht", 2, NoiseConfig(), max_envs=-1)
