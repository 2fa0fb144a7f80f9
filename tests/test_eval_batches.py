"""evaluate_policy in consecutive env batches (`max_envs`) gives the per-episode results of one batch."""

from types import SimpleNamespace

import jax
import numpy as np
import pytest

import s2l_jax.eval.run as run
from s2l_jax.envs import NoiseConfig
from s2l_jax.eval.metrics import still_summary
from s2l_jax.eval.run import EvalSetup
from s2l_jax.policies.decision import DecisionRule, Sampler
from s2l_jax.policies.unroll import HoverRecorder, still_counts, unroll

SPEC = SimpleNamespace(n_obs_steps=2, action_dim=2, context=0)


def _toward_block(policy, params, rule=DecisionRule(), sampler=Sampler(), agent_dims=()):
    """A deterministic stand-in for the sampled policy: a 16-step window of targets from just below the
    block's position downwards (2 px a step), its first 8 executed."""

    def act(obs, ctx, mask, key):
        target = obs[:, -1, 2:4] + np.array([0.0, -20.0])
        window = target[:, None] + np.arange(16)[None, :, None] * np.array([0.0, -2.0])
        return window[:, :8], {"window": window}

    return act


def _with_window(act):
    """A stand-in decision that returns actions only, with its actions as the predicted window."""

    def decide(obs, ctx, mask, key):
        actions = act(obs, ctx, mask, key)
        return actions, {"window": actions}

    return decide


@pytest.mark.parametrize("kind", ["bid_step", "bid"])
def test_batched_evaluation_equals_one_batch(monkeypatch, kind):
    monkeypatch.setattr(run, "make_act_fn", _toward_block)
    policy = SimpleNamespace(spec=SPEC)
    noise = NoiseConfig(kind=kind, level=1.0)
    whole = run.evaluate_policy(policy, None, EvalSetup("pusht", 5), noise)
    split = run.evaluate_policy(policy, None, EvalSetup("pusht", 5, max_envs=2), noise)
    assert split["seeds"] == whole["seeds"] == list(range(100000, 100005))
    for k in ("scores", "successes", "lengths", "mean_score", "success_rate", "mean_length", "still_steps", "still_fraction"):  # fmt: skip
        assert split[k] == whole[k], k
    assert max(whole["scores"]) > 0.0  # the episodes did something
    with pytest.raises(ValueError, match="max_envs must be >= 0"):
        EvalSetup("pusht", 2, max_envs=-1)


def test_a_given_act_fn_replaces_the_policy_decisions(monkeypatch):
    # the policy's own decision function must not be built when an act_fn is passed
    def no_make(*args, **kwargs):
        raise AssertionError("make_act_fn called although act_fn was given")

    policy = SimpleNamespace(spec=SPEC)
    monkeypatch.setattr(run, "make_act_fn", _toward_block)
    built = run.evaluate_policy(policy, None, EvalSetup("pusht", 3))
    monkeypatch.setattr(run, "make_act_fn", no_make)
    calls = []
    toward = _toward_block(None, None)

    def counted(obs, ctx, mask, key):
        calls.append(obs.shape[0])
        return toward(obs, ctx, mask, key)

    given = run.evaluate_policy(policy, None, EvalSetup("pusht", 3), act_fn=counted)
    assert given["scores"] == built["scores"] and given["lengths"] == built["lengths"]
    assert calls and set(calls) == {3}  # one decision for all 3 envs at a time


def test_a_mode_seeking_pick_reaches_the_decision_function_and_the_summary(monkeypatch):
    seen = []

    def recording(policy, params, rule, sampler, agent_dims):
        seen.append((rule, sampler))
        return _toward_block(policy, params)

    monkeypatch.setattr(run, "make_act_fn", recording)
    policy = SimpleNamespace(spec=SPEC)
    setup = EvalSetup("pusht", 2)
    picked = run.evaluate_policy(policy, None, setup, rule=DecisionRule(num_candidates=8, mode_coef=-0.5))
    single = run.evaluate_policy(policy, None, setup, rule=DecisionRule(num_candidates=1))
    assert seen[0] == (DecisionRule(num_candidates=8, mode_coef=-0.5), Sampler())
    assert seen[1] == (DecisionRule(), Sampler())  # one candidate is one draw
    assert seen[1][0].info() is None
    assert picked["selection"] == {"num_candidates": 8, "mode_coef": -0.5} and "selection" not in single


def test_hovering_is_counted_for_a_parked_agent_and_not_for_a_circling_one():
    from s2l_jax.envs import make_batched_env

    def parked(obs, ctx, mask, key):  # one fixed target far from the block's start: the agent parks there
        return np.full((len(obs), 1, 2), 60.0)

    def circling(obs, ctx, mask, key):  # a target 40 px ahead on a circle: the agent never stops
        xy = obs[:, -1, 18:20] - 256.0
        ang = np.arctan2(xy[:, 1], xy[:, 0]) + 0.4
        return (256.0 + 150.0 * np.stack([np.cos(ang), np.sin(ang)], 1))[:, None]

    seeds = np.arange(100000, 100003)
    res = {}
    for name, act in (("parked", parked), ("circling", circling)):
        with make_batched_env("pusht", len(seeds), NoiseConfig()) as env:
            hover = HoverRecorder((18, 19), window=8, motion=5.0)
            raw = unroll(
                env, _with_window(act), SPEC, seeds, jax.random.key(0), max_steps=80, recorders=[hover]
            )
        res[name] = {"lengths": raw["lengths"].tolist(), **still_summary(raw["still_steps"], raw["lengths"])}
    parked_res, circling_res = res["parked"], res["circling"]
    assert parked_res["lengths"] == [80, 80, 80]
    # judged steps are the first 72 of 80; the agent parks within ~7 steps (measured: 66, 65, 65 still)
    assert all(60 <= n <= 72 for n in parked_res["still_steps"]), parked_res["still_steps"]
    assert parked_res["still_fraction"] == sum(parked_res["still_steps"]) / 240
    assert circling_res["still_steps"] == [0, 0, 0] and circling_res["still_fraction"] == 0.0


def test_still_counts_judge_each_episode_on_its_own_steps_only():
    # 3 envs over 6 recorded steps: env 0 parked for 6 steps, env 1 parked for 3 then gone (its later
    # positions jump but lie past its end), env 2 never ran; rule: < 1 unit over the next 2 steps
    parked = np.zeros(2)
    positions = [np.stack([parked, np.full(2, 100.0 * (t >= 3)), np.full(2, 7.0 * t)]) for t in range(6)]
    counts = still_counts(positions, np.array([6, 3, 0]), steps=2, motion=1.0)
    # env 0: steps 0..3 have a step two ahead inside the episode (4 judged, all still); env 1: step 0 only
    np.testing.assert_array_equal(counts, [4, 1, 0])
    assert counts.dtype == np.int64


def test_executed_context_without_env_noise_is_the_commanded_one(monkeypatch):
    # a plain env (no noise wrapper) executes what it is commanded: a student's context is the same
    # whichever source it reads, and the unroll does not need the wrapper's executed actions
    def context_chaser(policy, params, rule=DecisionRule(), sampler=Sampler(), agent_dims=()):
        def act(obs, ctx, mask, key):
            block = obs[:, -1, 2:4] + np.array([0.0, -20.0])
            last = np.where(mask[:, -1:], ctx[:, -1], obs[:, -1, 18:20])
            window = (0.5 * (last + block))[:, None]  # halfway from the last commanded action to the block
            return window, {"window": window}

        return act

    monkeypatch.setattr(run, "make_act_fn", context_chaser)
    policy = SimpleNamespace(spec=SimpleNamespace(n_obs_steps=2, action_dim=2, context=3))
    setup = EvalSetup("pusht", 3)
    commanded = run.evaluate_policy(policy, None, setup, context_source="commanded")
    executed = run.evaluate_policy(policy, None, setup, context_source="executed")
    assert executed["context_source"] == "executed" and commanded["context_source"] == "commanded"
    for k in ("scores", "lengths", "still_steps"):
        assert executed[k] == commanded[k], k
    with pytest.raises(ValueError, match="context_source must be one of"):
        run.evaluate_policy(policy, None, setup, context_source="noisy")
