"""Tests for the scripted Push-T expert: push model, determinism, styles, success and episode records."""

from __future__ import annotations

import numpy as np
import pytest

from s2l_jax.envs.pusht import PushTEnv
from s2l_jax.experts import pusht_faces as faces
from s2l_jax.experts.pusht_expert import STYLES, PushTExpert, run_expert_episode


def test_push_twist_hand_computed():
    # Bottom face at x = 60: lever 60, so the CoG moves 1/(1 + 3600/3000) = 1/2.2 per px, turning 60/6600.
    tw = faces.push_twist(np.array([0.0, 1.0]), 60.0)
    np.testing.assert_allclose(tw, [0.0, 1 / 2.2, 60 / 6600], rtol=1e-12)


def test_segment_levers():
    by_name = {s.name: s for s in faces.SEGMENTS}
    assert by_name["bottom"].lever(1.0) == pytest.approx(54.0)  # lever = x on the bottom face
    assert by_name["stem_right"].lever(1.0) == pytest.approx(116.0 - 45.0)
    assert by_name["bar_end_left"].lever(0.0) == pytest.approx(45.0 - 4.0)


def test_best_lever_pure_translation_pushes_through_cog():
    seg = next(s for s in faces.SEGMENTS if s.name == "bottom")
    u, fit, push = faces.best_lever(seg, np.array([0.0, 10.0, 0.0]), rho=60.0)
    assert float(seg.lever(u)) == pytest.approx(0.0, abs=1e-9)
    assert fit == pytest.approx(1.0)
    assert push == pytest.approx(10.0)


def test_best_lever_wrong_direction_has_no_fit():
    seg = next(s for s in faces.SEGMENTS if s.name == "bottom")
    _, fit, _ = faces.best_lever(seg, np.array([0.0, -10.0, 0.0]), rho=60.0)
    assert fit == 0.0


def test_deterministic_actions():
    a = run_expert_episode(100001)
    b = run_expert_episode(100001)
    np.testing.assert_array_equal(a["action"], b["action"])
    assert a["length"] == b["length"]


def test_style_override_changes_trajectory():
    if len(STYLES) < 2:
        pytest.skip("one style only")
    a = run_expert_episode(100000, style=0)
    b = run_expert_episode(100000, style=1)
    n = min(a["length"], b["length"])
    assert a["style"] == 0 and b["style"] == 1
    assert not np.allclose(a["action"][:n], b["action"][:n])


@pytest.mark.parametrize("seed", [100000, 100007, 100012])
def test_measured_seeds_succeed(seed):
    ep = run_expert_episode(seed)
    assert ep["success"]
    assert ep["score"] == pytest.approx(1.0)
    assert ep["length"] < 300


def test_episode_record_shapes_and_bounds():
    ep = run_expert_episode(100003)
    t = ep["length"]
    assert ep["obs"].shape == (t, 20) and ep["obs"].dtype == np.float32
    assert ep["action"].shape == (t, 2) and ep["action"].dtype == np.float32
    assert ep["state"].shape == (t, 5)
    assert ep["keypoint"].shape == (t, 9, 2)
    assert ep["n_contacts"].shape == (t, 1)
    assert np.all((ep["action"] >= 0) & (ep["action"] <= 512))
    assert np.all((ep["state"][:, 4] >= 0) & (ep["state"][:, 4] < 2 * np.pi))
    assert ep["first_face"] in faces.FACE_NAMES
    # The first record is the reset state, before any action.
    env = PushTEnv(legacy=True)
    env.reset(100003)
    np.testing.assert_allclose(ep["state"][0], env.get_state(), rtol=1e-6)
    np.testing.assert_allclose(ep["obs"][0], env.observation(), rtol=1e-6)


def test_act_returns_target_in_window():
    env = PushTEnv(legacy=True)
    env.reset(100005)
    expert = PushTExpert(style=0)
    for _ in range(20):
        target = expert.act_env(env)
        assert target.shape == (2,)
        assert np.all((target >= 0) & (target <= 512))
        env.step(target)
