"""RoboMimic scripted experts: the pose controller, per-seed styles, short runs, demo collection."""

import json

import ml_collections
import numpy as np
import pytest

pytest.importorskip("robosuite")

from s2l_jax.data.replay_store import load_replay
from s2l_jax.envs import robomimic_tasks as rt
from s2l_jax.experts.robomimic_collect import collect_robomimic_demos
from s2l_jax.experts.robomimic_expert import (
    R_DOWN,
    Scene,
    delta_action,
    gripper_rotation,
    read_scene,
    run_expert_episode,
    yaw_of,
)
from s2l_jax.experts.robomimic_plans import make_expert
from s2l_jax.pipeline.demos import collect_expert_demos


def test_delta_action_is_a_clipped_proportional_step():
    eef = np.array([0.1, 0.0, 1.0])
    # 1 cm in x within the 2 cm step limit → 0.01 / 0.05 = 0.2; same heading → no rotation
    a = delta_action(eef, R_DOWN, eef + np.array([0.01, 0, 0]), R_DOWN, grip=1.0, max_step=0.02)
    np.testing.assert_allclose(a, [0.2, 0, 0, 0, 0, 0, 1.0], atol=1e-12)
    # 30 cm away: the step is cut to 2 cm along the direction (0.6, 0.8, 0)
    a = delta_action(eef, R_DOWN, eef + np.array([0.18, 0.24, 0]), R_DOWN, grip=-1.0, max_step=0.02)
    np.testing.assert_allclose(a[:3], [0.24, 0.32, 0.0], atol=1e-12)
    # a 0.1 rad yaw error about world z: rotation part 0.1 / 0.5 = 0.2 (under the 0.25 rad limit)
    a = delta_action(eef, R_DOWN, eef, gripper_rotation(0.1), grip=-1.0, max_step=0.02)
    np.testing.assert_allclose(a[3:6], [0, 0, 0.2], atol=1e-9)


def test_yaw_and_gripper_rotation():
    quat = np.array([np.cos(0.35), 0, 0, np.sin(0.35)])  # 0.7 rad about z (w, x, y, z)
    assert np.isclose(yaw_of(quat), 0.7)
    rot = gripper_rotation(np.pi / 2)
    np.testing.assert_allclose(rot[:, 0], [-1, 0, 0], atol=1e-12)  # fingers close along world x
    np.testing.assert_allclose(rot[:, 2], [0, 0, -1], atol=1e-12)  # pointing down


def _scene(yaw: float) -> Scene:
    return Scene(np.zeros(3), R_DOWN, np.array([0.0, 0.1, 0.83]), yaw, np.zeros(2), {})


def test_styles_are_drawn_from_the_seed():
    styles = [make_expert("lift", s, _scene(0.3)).style for s in range(12)]
    assert {s["name"] for s in styles} == {"face0", "face1"}
    assert styles[3] == make_expert("lift", 3, _scene(0.3)).style  # same seed, same style
    assert len({round(s["approach"], 6) for s in styles}) == 12
    forced = make_expert("lift", 3, _scene(0.3), {"face": 1}).style
    assert forced["face"] == 1 and forced["name"] == "face1"
    with pytest.raises(ValueError, match="no scripted expert"):
        make_expert("pusht", 0, _scene(0.0))


def test_lift_expert_succeeds_and_abs_actions_replay_the_episode():
    ep = run_expert_episode("lift", 100_000)
    assert ep["success"] and ep["length"] < 100
    t = ep["length"]
    assert ep["obs"].shape == (t, 19) and ep["action"].shape == (t, 7) and ep["abs_action"].shape == (t, 10)
    assert np.abs(ep["action"]).max() <= 1.0
    np.testing.assert_allclose(np.linalg.norm(ep["abs_action"][:, 3:6], axis=1), 1.0, atol=1e-5)
    # the stored absolute actions are the OSC goals of the delta rollout: replaying them in the absolute
    # mode reproduces the episode
    env = rt.make_env("lift", "abs")
    obs = [env.reset(seed=100_000)]
    for a in ep["abs_action"][:-1]:
        obs.append(env.step(a.astype(np.float64))[0])
    np.testing.assert_allclose(np.array(obs), ep["obs"], atol=1e-4)
    assert env.step(ep["abs_action"][-1].astype(np.float64))[3]["success"]


@pytest.mark.parametrize("task", ["can", "square"])
def test_can_and_square_experts_succeed_on_a_seed(task):
    ep = run_expert_episode(task, 100_001)
    assert ep["success"], ep["last_phase"]
    assert ep["obs"].shape == (ep["length"], 23) and ep["length"] < 300


def test_collect_demos_writes_a_resumable_store(tmp_path):
    d = ml_collections.ConfigDict({"num_episodes": 2, "seed_start": 5, "workers": 1, "keep_failures": True})
    summary = collect_robomimic_demos("lift", d, tmp_path)
    replay = load_replay(tmp_path / "demos.zarr")
    assert replay.num_episodes == 2 and summary["success_rate"] == 1.0
    assert [e["seed"] for e in replay.episodes] == [5, 6]
    assert {k: v.shape[1:] for k, v in replay.data.items()} == {
        "obs": (19,),
        "action": (7,),
        "abs_action": (10,),
    }
    assert summary["num_steps"] == replay.num_steps == sum(e["length"] for e in replay.episodes)
    assert json.loads((tmp_path / "summary.json").read_text())["mean_length"] == summary["mean_length"]
    d.num_episodes = 3  # resumes: only seed 7 is new (through the task-dispatching entry point)
    assert collect_expert_demos(d, tmp_path, task="lift")["num_episodes"] == 3
    assert [e["seed"] for e in load_replay(tmp_path / "demos.zarr").episodes] == [5, 6, 7]


@pytest.mark.parametrize("task", ["lift", "can", "square"])
def test_progress_rises_over_an_expert_episode(task):
    env = rt.make_env(task)
    env.reset(seed=100_000)
    start = best = env.progress()
    assert env.get_state().shape == (1 + env.sim.model.nq + env.sim.model.nv,)
    expert = make_expert(task, 100_000, read_scene(env))
    done = False
    while not done:
        _, _, done, info = env.step(expert.act(read_scene(env)))
        best = max(best, info["progress"])
    assert info["success"] and start < -0.1 and best - start > 0.1
    if task == "lift":  # grasped and lifted to the success height: both distances are about 0
        assert info["progress"] == pytest.approx(0.0, abs=0.01)


@pytest.mark.slow
@pytest.mark.parametrize(("task", "minimum"), [("lift", 0.95), ("can", 0.9), ("square", 0.8)])
def test_expert_success_over_ten_seeds(task, minimum):
    env = rt.make_env(task)
    success = [run_expert_episode(task, 100_000 + i, env)["success"] for i in range(10)]
    assert np.mean(success) >= minimum
