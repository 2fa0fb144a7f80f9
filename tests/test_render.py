"""Rendering: goal/agent colours land where the geometry says, and GIFs round-trip."""

import numpy as np
from PIL import Image

from s2l_jax.envs import pusht_geometry as geom
from s2l_jax.envs.render import render_pusht, save_gif


def test_frame_colours_at_known_points():
    frame = render_pusht(np.array([100.0, 100.0, 0.0]), np.array([400.0, 100.0]), size=512)
    assert frame.shape == (512, 512, 3) and frame.dtype == np.uint8
    goal_stem = geom.local_to_world(np.array([[0.0, 80.0]]), geom.GOAL_POSE)[0].astype(int)
    assert tuple(frame[goal_stem[1], goal_stem[0]]) == (144, 238, 144)
    assert tuple(frame[100, 400]) == (65, 105, 225)  # agent centre (row = y)
    assert tuple(frame[115, 100]) == (119, 136, 153)  # block bar at local (0, 15)


def test_gif_round_trip(tmp_path):
    frames = [render_pusht(geom.GOAL_POSE, np.array([50.0 + 10 * i, 50.0]), size=64) for i in range(5)]
    path = save_gif(frames, tmp_path / "ep.gif")
    with Image.open(path) as im:
        assert im.n_frames == 5
