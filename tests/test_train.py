"""Training loop: EMA formula, bit-identical resume, NaN guard, checkpoint restore and evaluation."""

import json
import os
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.configs import pusht_teacher
from s2l_jax.data.normalizer import min_max
from s2l_jax.pipeline.checkpoint_eval import evaluate_checkpoint
from s2l_jax.pipeline.stages import make_validator
from s2l_jax.policies.decision import DecisionRule, Sampler
from s2l_jax.policies.diffusion_policy import make_policy
from s2l_jax.train.checkpoint import load_policy
from s2l_jax.train.loop import _check_finite, train_and_evaluate
from s2l_jax.train.state import ema_decay


def test_ema_decay_formula():
    steps = jnp.array([0, 1, 9, 10**8])
    expected = [0.0, 1 - 2**-0.75, 1 - 10**-0.75, 0.9999]
    np.testing.assert_allclose(np.asarray(ema_decay(steps)), expected, rtol=1e-6)


def _smoke_config(path):
    c = pusht_teacher.get_config("smoke")
    c.data.path = path
    c.eval.val_episodes = 0  # resume equality is about the optimizer state, not the evaluator
    return c


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def test_resume_is_bit_identical(circle_demos, tmp_path):
    c = _smoke_config(circle_demos)
    full = train_and_evaluate(c, tmp_path / "full")
    part = train_and_evaluate(c, tmp_path / "resumed", stop_at=20)  # "killed" after the step-20 checkpoint
    assert part["steps"] == 20 and not part["finished"]
    run_id = lambda d: json.loads((tmp_path / d / "ckpt" / "policy.json").read_text())["id"]
    first_id = run_id("resumed")
    rest = train_and_evaluate(c, tmp_path / "resumed")
    assert (
        run_id("resumed") == first_id != run_id("full")
    )  # a resumed run keeps its id; another run has its own
    assert rest["resumed_from"] == 20 and rest["finished"] and full["finished"]
    _, ema_full, _ = load_policy(tmp_path / "full" / "ckpt", which="latest")
    _, ema_res, _ = load_policy(tmp_path / "resumed" / "ckpt", which="latest")
    for a, b in zip(_leaves(ema_full), _leaves(ema_res), strict=True):
        np.testing.assert_array_equal(a, b)
    losses = [json.loads(line)["loss"] for line in open(tmp_path / "full" / "metrics.jsonl")]
    assert len(losses) == 4 and all(np.isfinite(losses))


def test_checkpoint_restores_on_a_machine_without_its_device(circle_demos, tmp_path):
    """A checkpoint saved from a device this process lacks (as a CPU-written one read on a GPU machine)
    restores onto this process's own device."""
    import subprocess
    import sys

    script = (
        "import jax, sys\n"
        "jax.config.update('jax_default_device', jax.devices()[1])\n"
        "from tests.test_train import _smoke_config\n"
        "from s2l_jax.train.loop import train_and_evaluate\n"
        "c = _smoke_config(sys.argv[1]); c.train.num_steps = 10; c.train.eval_every = 10\n"
        "train_and_evaluate(c, sys.argv[2])\n"
        "print(sorted(d.id for d in jax.numpy.zeros(1).devices()))\n"
    )
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, "-c", script, str(circle_demos), str(tmp_path / "run")],
        capture_output=True, text=True, env=env, cwd=Path(__file__).parents[1], timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    # the saving process trained (and saved) on its second device, cpu:1, which this process lacks
    assert proc.stdout.strip().splitlines()[-1] == "[1]" and jax.device_count() == 1
    _, params, _ = load_policy(tmp_path / "run" / "ckpt", which="latest")
    assert {d.id for d in jax.tree.leaves(params)[0].devices()} == {jax.local_devices()[0].id}
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(params))


def test_nan_guard_names_the_step():
    with pytest.raises(FloatingPointError, match="step 7"):
        _check_finite({"loss": float("nan"), "grad_norm": 1.0}, 7)


def test_checkpoint_restore_and_eval(circle_demos, tmp_path, monkeypatch):
    c = _smoke_config(circle_demos)
    c.eval.val_episodes, c.eval.max_steps = 2, 50  # short episodes: these check code paths, not scores
    train_and_evaluate(c, tmp_path / "run", validate=make_validator(c))
    report = evaluate_checkpoint(
        tmp_path / "run" / "ckpt",
        tmp_path / "eval",
        {"eval": {"num_episodes": 2, "noise_levels": (0.0, 1.0), "max_steps": 40}},
    )
    assert [r["noise"]["level"] for r in report["results"]] == [0.0, 1.0]
    for r in report["results"]:
        assert r["n_episodes"] == 2 and 0.0 <= r["mean_score"] <= 1.0
        assert max(r["lengths"]) <= 40 and r["max_steps"] == 40  # the command line's episode limit
    assert (tmp_path / "eval" / "eval.json").exists() and (tmp_path / "eval" / "eval.png").exists()
    assert report["sampler"] == {"method": "ddpm", "num_steps": c.diffusion.num_inference_steps}

    # another sampler by override reaches the policy's act function
    import s2l_jax.eval.run as run

    seen = []
    real = run.make_act_fn
    monkeypatch.setattr(run, "make_act_fn", lambda *a, **kw: seen.append((*a[2:], kw)) or real(*a, **kw))
    ddim = evaluate_checkpoint(
        tmp_path / "run" / "ckpt",
        tmp_path / "eval_ddim",
        {"eval": {"num_episodes": 2, "noise_levels": (0.0,), "sampler": {"method": "ddim", "num_steps": 2}}},
    )
    assert ddim["sampler"] == {"method": "ddim", "num_steps": 2}
    # (rule, sampler, the task's agent dims): one draw per decision, with the overriding sampler
    assert seen == [(DecisionRule(), Sampler("ddim", 2), (18, 19), {})]
    assert report["n_action_steps"] == ddim["n_action_steps"] == c.policy.n_action_steps

    # executing another number of actions per chunk rebuilds the policy with it
    policies = []
    monkeypatch.setattr(run, "make_act_fn", lambda *a, **kw: policies.append(a[0]) or real(*a, **kw))
    three = evaluate_checkpoint(
        tmp_path / "run" / "ckpt",
        tmp_path / "eval_n3",
        {"eval": {"num_episodes": 2, "noise_levels": (0.0,), "n_action_steps": 3}},
    )
    assert three["n_action_steps"] == 3 and [p.spec.n_action_steps for p in policies] == [3]

    # a colder sampler start and the validation seeds instead of the test seeds
    policies.clear()
    val = evaluate_checkpoint(
        tmp_path / "run" / "ckpt",
        tmp_path / "eval_val",
        {"eval": {"num_episodes": 2, "noise_levels": (0.0,), "init_noise_scale": 0.5, "seed_start": 200_000}},
    )
    assert val["init_noise_scale"] == 0.5 and [p.spec.init_noise_scale for p in policies] == [0.5]
    assert val["which"] == "best"
    latest = evaluate_checkpoint(
        tmp_path / "run" / "ckpt",
        tmp_path / "eval_latest",
        {"eval": {"num_episodes": 1, "noise_levels": (0.0,), "which": "latest"}},
    )
    assert latest["which"] == "latest" and latest["results"][0]["n_episodes"] == 1
    # eval.json names the train state it restored: the last step's, or the best validation's
    assert latest["restored"] == {"which": "latest", "step": c.train.num_steps}
    vals = {
        r["step"]: r["val_score"]
        for r in map(json.loads, open(tmp_path / "run" / "metrics.jsonl"))
        if "val_score" in r
    }
    assert sorted(vals) == [20, 40] and report["restored"]["which"] == "best"
    if vals[20] != vals[40]:
        assert report["restored"]["step"] == max(vals, key=vals.get)
    with pytest.raises(ValueError, match="'best' or 'latest'"):
        evaluate_checkpoint(tmp_path / "run" / "ckpt", tmp_path / "eval_bad", {"eval": {"which": "last"}})
    assert val["results"][0]["seeds"] == [200_000, 200_001] and report["results"][0]["seeds"] == [
        100_000,
        100_001,
    ]
    with pytest.raises(ValueError, match="exceeds horizon"):
        evaluate_checkpoint(
            tmp_path / "run" / "ckpt", tmp_path / "eval_bad", {"eval": {"n_action_steps": c.policy.horizon}}
        )

    # validation decides as config.eval.rule / eval.sampler say (the policy is evaluated so): one draw by default
    import s2l_jax.pipeline.validation as validation

    calls = []
    monkeypatch.setattr(validation, "make_act_fn", lambda *a, **kw: calls.append(a[2:4]) or real(*a, **kw))
    policy, params, _ = load_policy(tmp_path / "run" / "ckpt")
    key = jax.random.key(0)
    c.eval.val_episodes = 1  # seed 200000
    one = make_validator(c)(policy, params, key)
    c.eval.rule.num_candidates, c.eval.rule.mode_coef = 4, -0.5
    picked = make_validator(c)(policy, params, key)
    assert calls == [(DecisionRule(), Sampler()), (DecisionRule(4, -0.5), Sampler())]
    assert 0.0 <= one["mean_score"] <= 1.0 and 0.0 <= picked["mean_score"] <= 1.0
    c.eval.val_episodes = 0
    assert make_validator(c) is None  # no validation episodes: no validator, no best checkpoint


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"policy\.json is missing \(the folder does not exist\)"):
        load_policy(tmp_path / "nothing")
    # a stage folder given where its ckpt/ was meant is pointed there
    (tmp_path / "student" / "ckpt").mkdir(parents=True)
    (tmp_path / "student" / "ckpt" / "policy.json").write_text("{}")
    hint = f"policy.json is missing; did you mean {tmp_path / 'student' / 'ckpt'}?"
    with pytest.raises(FileNotFoundError, match=re.escape(hint)):
        load_policy(tmp_path / "student")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"policy\.json is missing$"):
        load_policy(tmp_path / "empty")


def test_relative_actions_train_and_predict_around_the_agent(circle_demos, tmp_path):
    """action_origin=(18, 19): windows are stored relative to the newest frame's agent position, the
    normalizer is fitted on those, and predict adds the agent position back (shifting the agent by d px
    shifts a chunk sampled with the same key by exactly d px)."""
    from s2l_jax.data.training_set import chunk_training_set, relative_to_origin

    c = _smoke_config(circle_demos)
    c.policy.action_origin = (18, 19)
    train_and_evaluate(c, tmp_path / "run")
    policy, params, _ = load_policy(tmp_path / "run" / "ckpt")
    assert policy.spec.action_origin == (18, 19)

    obs = np.random.default_rng(0).uniform(100, 400, (4, 20)).astype(np.float32)
    act = obs[:, 18:20] + np.array([[3.0, -5.0]], np.float32)  # always 3 px right, 5 px up of the agent
    w = chunk_training_set(obs, act, np.array([4]), 2, 4, 2)
    rel = relative_to_origin(w, (18, 19))
    # the first window's slots hold actions of different steps, but each is relative to the newest frame
    np.testing.assert_allclose(rel[:, 1], act[np.minimum(np.arange(len(rel)), 3)] - w["obs"][:, -1, 18:20])
    assert relative_to_origin(w, ()) is w["action"]

    o = jnp.asarray(np.random.default_rng(1).uniform(100, 400, (2, 2, 20)), jnp.float32)
    key = jax.random.key(3)
    chunk = policy.predict(params, o, key)
    denoised = policy.action_norm.unnormalize(
        policy.sample_normalized(params, policy.obs_norm.normalize(o), key)
    )
    np.testing.assert_allclose(np.asarray(chunk), np.asarray(denoised + o[:, -1:, 18:20]), rtol=1e-6)
    # the action normalizer is the one fitted on the relative windows of the demos
    from s2l_jax.data.training_set import fit_normalizers
    from s2l_jax.train.data import load_demos

    d_obs, d_act, ends = load_demos(c)
    rel_all = relative_to_origin(chunk_training_set(d_obs, d_act, ends, 2, 16, 8), (18, 19))
    _, expected = fit_normalizers(d_obs, rel_all.reshape(-1, 2), "pusht")
    for x in (np.zeros(2), np.array([-30.0, 55.0])):
        np.testing.assert_allclose(policy.action_norm.normalize(x), expected.normalize(x), rtol=1e-6)
    cands = policy.predict(params, o, key, num_candidates=3)
    assert cands.shape == (2, 3, policy.spec.horizon, 2)


def test_relative_actions_reject_a_student():
    from s2l_jax.policies.diffusion_policy import PolicySpec

    with pytest.raises(ValueError, match="action_origin"):
        PolicySpec(obs_dim=20, action_dim=2, context=8, action_origin=(18, 19))
    with pytest.raises(ValueError, match="one obs dim per action dim"):
        PolicySpec(obs_dim=20, action_dim=2, action_origin=(18,))


def test_train_timesteps_sampler_trains_on_the_sampler_levels():
    from s2l_jax.policies.diffusion_policy import PolicySpec

    base = {"obs_dim": 20, "action_dim": 2, "sampler": "ddim", "num_inference_steps": 3}
    assert PolicySpec(**base).train_timesteps == "all"
    with pytest.raises(ValueError, match="unknown train_timesteps 'some'"):
        PolicySpec(**base, train_timesteps="some")
    c = pusht_teacher.get_config("cpu")
    c.model.down_dims, c.model.diffusion_step_embed_dim = (8, 16), 8
    c.diffusion.sampler, c.diffusion.num_inference_steps = "ddim", 3
    norm = min_max(np.stack([np.zeros(20), np.full(20, 512.0)]))
    act_norm = min_max(np.stack([np.zeros(2), np.full(2, 512.0)]))
    assert make_policy(c, norm, act_norm).loss_timesteps() is None
    c.diffusion.train_timesteps = "sampler"
    policy = make_policy(c, norm, act_norm)
    np.testing.assert_array_equal(np.asarray(policy.loss_timesteps()), [99, 66, 32])


def test_cli_missing_checkpoint_is_one_line(tmp_path):
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-m", "experiments", "eval", "--checkpoint", str(tmp_path / "none")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 1
    assert (
        r.stderr.strip().splitlines()[-1]
        == f"error: no checkpoint at {tmp_path / 'none'}: policy.json is missing (the folder does not exist)"
    )
    assert "Traceback" not in r.stderr
