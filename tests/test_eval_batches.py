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


def test_a_given_act_fn_replaces_the_policy_decisions(monkeypatch):
    # the policy's own decision function must not be built when an act_fn is passed
    def no_make(*args, **kwargs):
        raise AssertionError("make_act_fn called although act_fn was given")

    policy = SimpleNamespace(spec=SimpleNamespace(n_obs_steps=2, action_dim=2, context=0))
    monkeypatch.setattr(run, "make_act_fn", _toward_block)
    built = run.evaluate_policy(policy, None, "pusht", 3, NoiseConfig())
    monkeypatch.setattr(run, "make_act_fn", no_make)
    calls = []
    toward = _toward_block(None, None)

    def counted(obs, ctx, mask, key):
        calls.append(obs.shape[0])
        return toward(obs, ctx, mask, key)

    given = run.evaluate_policy(policy, None, "pusht", 3, NoiseConfig(), act_fn=counted)
    assert given["scores"] == built["scores"] and given["lengths"] == built["lengths"]
    assert calls and set(calls) == {3}  # one decision for all 3 envs at a time
