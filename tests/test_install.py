"""The install from the README gives working robosuite and MuJoCo-MJX side by side."""

import numpy as np


def test_mjx_jits_a_step():
    import jax
    import mujoco
    from mujoco import mjx

    xml = '<mujoco><worldbody><body pos="0 0 1"><freejoint/><geom type="sphere" size=".1"/></body></worldbody></mujoco>'
    model = mjx.put_model(mujoco.MjModel.from_xml_string(xml))
    data = mjx.make_data(model)
    step = jax.jit(mjx.step)
    for _ in range(10):
        data = step(model, data)
    # free fall: z decreases, and MJX agrees with the CPU simulator
    cpu_model = mujoco.MjModel.from_xml_string(xml)
    cpu = mujoco.MjData(cpu_model)
    for _ in range(10):
        mujoco.mj_step(cpu_model, cpu)
    assert float(data.qpos[2]) < 1.0
    np.testing.assert_allclose(np.asarray(data.qpos), cpu.qpos, atol=1e-5)


def test_robosuite_lift_steps():
    import robosuite

    env = robosuite.make(
        "Lift",
        robots="Panda",
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
        control_freq=20,
    )
    obs = env.reset()
    assert obs["cube_pos"].shape == (3,) and obs["robot0_eef_pos"].shape == (3,)
    start = obs["robot0_eef_pos"].copy()
    for _ in range(10):
        obs, _, _, _ = env.step(np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]))
    assert obs["robot0_eef_pos"][2] > start[2] + 0.01  # OSC_POSE delta +z moves the hand up
    env.close()
