"""Push-T fidelity tests against values derived by hand from DP's env semantics."""

import numpy as np
import pytest

from s2l_jax.envs import pusht
from s2l_jax.envs import pusht_geometry as geom
from s2l_jax.envs.pusht import PushTEnv


@pytest.mark.parametrize("seed", [0, 100000, 100042])
def test_initial_state_matches_random_state_draws(seed):
    rs = np.random.RandomState(seed)
    expected = [rs.randint(50, 450), rs.randint(50, 450), rs.randint(100, 400), rs.randint(100, 400)]
    angle = rs.randn() * 2 * np.pi - np.pi
    env = PushTEnv(legacy=True)
    env.reset(seed=seed)
    state = env.get_state()
    np.testing.assert_allclose(state[:2], expected[:2])
    # Legacy order: position first, then the angle rotates the body about its CoG at local (0, 45), so the
    # origin ends at cog - R(angle) @ (0, 45) with cog = position + (0, 45).
    x0, y0 = expected[2], expected[3]
    origin = np.array([x0 + 45 * np.sin(angle), y0 + 45 - 45 * np.cos(angle)])
    np.testing.assert_allclose(state[2:4], origin, atol=1e-6)
    np.testing.assert_allclose(state[4], angle % (2 * np.pi), atol=1e-9)


def test_seed_zero_hand_values():
    env = PushTEnv()
    obs = env.reset(seed=0)
    np.testing.assert_allclose(env.get_state(), [222.0, 97.0, 222.99383, 381.59904, 3.0079995], atol=1e-4)
    np.testing.assert_allclose(obs[-2:], [222.0, 97.0])
    assert obs.shape == (20,) and obs.dtype == np.float32


def test_coverage_is_one_at_goal_with_non_legacy_reset():
    env = PushTEnv(legacy=False)
    env.reset(state=np.array([50.0, 50.0, 256.0, 256.0, np.pi / 4]))
    info = env.info()
    np.testing.assert_allclose(info["block_pose"], geom.GOAL_POSE, atol=1e-9)
    assert info["coverage"] == pytest.approx(1.0, abs=1e-9)
    _, reward, done, info = env.step(np.array([50.0, 50.0]))
    assert reward == 1.0 and done and info["success"]


def test_coverage_of_shifted_block():
    # A shift of d pixels along x uncovers the T's vertical extent (30 + 90 = 120 px) times d.
    pose = geom.GOAL_POSE.copy()
    d = 2.0
    pose[:2] += d * np.array([np.cos(np.pi / 4), np.sin(np.pi / 4)])
    assert geom.coverage(pose) == pytest.approx(1 - 120 * d / 6300, abs=1e-9)
    assert geom.reward_from_coverage(0.5) == pytest.approx(0.5 / 0.95)


def test_pd_response_to_step_target():
    env = PushTEnv()
    env.reset(state=np.array([100.0, 100.0, 400.0, 400.0, 0.0]))
    target = np.array([130.0, 100.0])
    x, v = np.array([100.0, 100.0]), np.zeros(2)
    for _ in range(3):
        env.step(target)
        for _ in range(10):  # DP: v += (kp (a - x) - kv v) dt, then the kinematic body moves x += v dt
            v = v + (100.0 * (target - x) - 20.0 * v) * 0.01
            x = x + v * 0.01
        np.testing.assert_allclose(env.info()["pos_agent"], x, atol=1e-9)
        np.testing.assert_allclose(env.info()["vel_agent"], v, atol=1e-9)
    # first substep by hand: v = 100 * 30 * 0.01 = 30 px/s, x = 100 + 0.3
    assert x[0] > 100.3


def test_block_moves_when_pushed_and_stops_when_contact_ends():
    env = PushTEnv(legacy=False)
    # Block at angle 0: the bar's bottom face is y = 300; the agent sits below it at y = 250.
    env.reset(state=np.array([256.0, 250.0, 256.0, 300.0, 0.0]))
    start = env.info()["block_pose"].copy()
    for _ in range(10):
        _, _, _, info = env.step(np.array([256.0, 320.0]))
    pushed = info["block_pose"]
    assert pushed[1] > start[1] + 10  # pushed along +y
    assert abs(pushed[0] - start[0]) < 1e-6 and abs(pushed[2]) < 1e-6  # centred push: no sideways/rotation
    for _ in range(10):
        _, _, _, info = env.step(np.array([256.0, 100.0]))  # retreat
    after_retreat = info["block_pose"].copy()
    for _ in range(5):
        _, _, _, info = env.step(np.array([256.0, 100.0]))
    np.testing.assert_allclose(info["block_pose"], after_retreat, atol=1e-9)  # quasi-static: it stays


def test_keypoints_under_rotation():
    kp = geom.keypoints(np.array([10.0, 20.0, np.pi / 2]))
    # rotating (x, y) by +90° gives (-y, x); the first local keypoint is (9.27, 90.04)
    np.testing.assert_allclose(kp[0], [10.0 - 90.04, 20.0 + 9.27], atol=1e-9)
    np.testing.assert_allclose(kp[1], [10.0 + 1.19, 20.0 - 60.98], atol=1e-9)


def test_observation_layout_and_episode_limit():
    env = PushTEnv(max_steps=5)
    obs = env.reset(seed=3)
    pose = env.info()["block_pose"]
    np.testing.assert_allclose(obs[:18].reshape(9, 2), geom.keypoints(pose), rtol=1e-6)
    done = False
    for i in range(5):
        _, _, done, _ = env.step(np.array([10.0, 10.0]))
        assert done == (i == 4)


def test_bad_actions_raise():
    env = PushTEnv()
    with pytest.raises(RuntimeError):
        env.step(np.zeros(2))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([np.nan, 1.0]))


def test_moment_and_mass_follow_dp():
    bodies = pusht.make_space()
    assert bodies.block.mass == 1.0
    assert bodies.block.moment == pytest.approx(3000.0)
    assert tuple(bodies.block.center_of_gravity) == (0.0, 45.0)
    assert all(s.friction == 0 for s in bodies.space.shapes)
