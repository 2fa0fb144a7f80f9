"""The MJX twin's walls are pymunk's thin segments: a block pushed partly across a wall is not ejected."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from s2l_jax.envs import mjx_pusht as mp
from s2l_jax.envs import pusht
from s2l_jax.envs import pusht_geometry as geom
from s2l_jax.envs.mjx_pusht_model import PhysicsParams, parse_physics, pusht_xml, wall_planes

# The T turned by π/2 (stem pointing at the left wall), its bar pressed into the wall and its stem
# lying across the wall, mostly outside the arena; the agent pushes the bar's end along the wall.
#   0: bar x ∈ [6, 36], 1 px into the inner face (x = 7); stem x ∈ [-84, 6]: pymunk pushes the stem
#      out across the wall (it overlaps the segment by 3 px on the outside, by 91 px on the inside).
#   1: bar x ∈ [0, 30], 7 px in; stem x ∈ [-90, 0], clear of the segment: pymunk pushes the bar in.
STATES = np.array([[21.0, 326.0, 36.0, 250.0, np.pi / 2], [21.0, 326.0, 30.0, 250.0, np.pi / 2]])
ACTIONS = STATES[:, :2] - [0.0, 5.0]  # a 5 px push down, along the wall
# The least overlap that pymunk resolves in each state (px): see above.
OVERLAP = np.array([3.0, 7.0])


def _pymunk_step(state: np.ndarray, action: np.ndarray) -> np.ndarray:
    b = pusht.make_space()
    b.agent.position = tuple(state[:2])
    b.block.angle = state[4]  # the angle first: setting it turns the body about its centre of gravity
    b.block.position = tuple(state[2:4])
    b.space.reindex_shapes_for_body(b.block)
    pusht.pd_substeps(b, action)
    return pusht.block_pose(b)


@pytest.fixture(scope="module")
def pymunk_poses():
    return np.stack([_pymunk_step(s, a) for s, a in zip(STATES, ACTIONS)])


def _twin_poses(physics: PhysicsParams) -> np.ndarray:
    env = mp.make_env(physics)
    step = jax.jit(jax.vmap(lambda s, a: mp.physics_step(env, mp.reset(env, s).data, a).qpos[2:5]))
    states, actions = jnp.asarray(STATES, jnp.float32), jnp.asarray(ACTIONS, jnp.float32)
    # XLA's backend optimisations off: half the compile time, for one call
    step = step.lower(states, actions).compile(compiler_options={"xla_backend_optimization_level": 0})
    return np.asarray(step(states, actions), np.float64)


def _keypoint_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.linalg.norm(geom.keypoints(a) - geom.keypoints(b), axis=-1).mean(-1)


def test_block_across_a_wall_moves_like_pymunk(pymunk_poses):
    got = _twin_poses(PhysicsParams())
    # pymunk's collision bias removes 1 − 0.9^0.6 = 6.1% of an overlap per 0.01 s substep (47% per step),
    # the twin's contacts (solref 0.02/5) about 1% per substep: the twin lags pymunk by up to half the
    # overlap per step. Measured keypoint errors: 1.28 and 2.48 px; the earlier half-space walls: 272
    # and 269 px (the block thrown 270 px into the arena).
    err = _keypoint_error(got, pymunk_poses)
    assert (err < 0.5 * OVERLAP).all(), err
    moved, want = got - STATES[:, 2:], pymunk_poses - STATES[:, 2:]
    # the push along the wall itself (pymunk −0.376 and −0.392 px, the twin −0.377 in both)
    np.testing.assert_allclose(moved[:, 1], want[:, 1], atol=0.02)
    assert np.sign(moved[:, 0]).tolist() == np.sign(want[:, 0]).tolist() == [-1.0, 1.0]  # out, then in
    assert np.abs(moved[:, 2]).max() < 0.01


def test_half_space_walls_eject_that_block(pymunk_poses):
    got = _twin_poses(parse_physics("earlier"))  # the earlier model
    assert (_keypoint_error(got, pymunk_poses) > 100.0).all()
    assert (got[:, 0] - STATES[:, 2] > 200.0).all()


OUT_STEM_LEFT = [0, 0, 0, 0, 1, 0, 0, 0]  # planes: bar-left, -right, -bottom, -top, then the stem's


@pytest.mark.parametrize(
    ("pose", "outwards"),
    [
        ((36.0, 250.0, np.pi / 2), OUT_STEM_LEFT),  # STATES[0]: the stem out across the left wall
        ((30.0, 250.0, np.pi / 2), OUT_STEM_LEFT),  # STATES[1]: the stem beyond it, touching nothing
        ((256.0, 256.0, 0.3), [0] * 8),  # inside the arena
        ((256.0, -20.0, 0.0), [0, 0, 1, 0, 0, 0, 0, 0]),  # the bar at y ∈ [-20, 10]: 27 px in, 7 out
        ((256.0, -2.0, 0.0), [0] * 8),  # the bar at y ∈ [-2, 28]: 9 px in, 25 out
    ],
)
def test_wall_planes_face_the_side_the_box_leaves_by(pose, outwards):
    env = mp.make_env()
    m = mp.contact_model(env, jnp.asarray(pose, jnp.float32))
    t = wall_planes()
    facing_out = [bool(np.allclose(q, o, atol=1e-6)) for q, o in zip(np.asarray(m.geom_quat[:8]), t.quat_out)]
    assert facing_out == [bool(v) for v in outwards]
    np.testing.assert_allclose(
        np.asarray(m.geom_pos[:8]), np.where(np.array(outwards)[:, None], t.pos_out, t.pos_in)
    )


def test_wall_models_and_earlier_model_kept():
    assert mp.make_env().model.npair == 2 + 32  # agent–block, and each box corner against each wall
    with pytest.raises(ValueError, match="unknown wall model 'bricks'"):
        pusht_xml(PhysicsParams(walls="bricks"))
    old = pusht_xml(parse_physics("earlier"))
    assert 'type="plane"' in old and "corner" not in old
    assert "eulerdamp" not in old and "max_contact_points" not in old  # MuJoCo's defaults, as before
