"""Off-screen Push-T rendering to RGB frames (PIL, no window) and GIF export."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from s2l_jax.envs import pusht_geometry as geom

_GOAL = (144, 238, 144)  # DP's colours: LightGreen goal, LightSlateGray block, RoyalBlue agent
_BLOCK = (119, 136, 153)
_AGENT = (65, 105, 225)
_WALL = (211, 211, 211)
_ACTION = (220, 20, 60)


def render_pusht(
    block_pose: np.ndarray,
    agent_pos: np.ndarray,
    action: np.ndarray | None = None,
    size: int = 256,
    text: str | None = None,
) -> np.ndarray:
    """Draws one Push-T frame (size, size, 3) uint8; pixel rows are the env's y axis, as in DP."""
    scale = size / geom.WINDOW_SIZE
    img = Image.new("RGB", (size, size), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    draw.rectangle(
        [5 * scale, 5 * scale, 506 * scale, 506 * scale], outline=_WALL, width=max(1, int(4 * scale))
    )
    for pose, colour in ((geom.GOAL_POSE, _GOAL), (block_pose, _BLOCK)):
        for verts in geom.T_POLYGONS:
            pts = geom.local_to_world(verts, np.asarray(pose)) * scale
            draw.polygon([tuple(p) for p in pts], fill=colour)
    r = geom.AGENT_RADIUS * scale
    ax, ay = np.asarray(agent_pos) * scale
    draw.ellipse([ax - r, ay - r, ax + r, ay + r], fill=_AGENT)
    if action is not None:
        tx, ty = np.asarray(action) * scale
        m = max(2.0, 6 * scale)
        draw.line([tx - m, ty, tx + m, ty], fill=_ACTION, width=2)
        draw.line([tx, ty - m, tx, ty + m], fill=_ACTION, width=2)
    if text:
        draw.text((4, 4), text, fill=(0, 0, 0))
    return np.asarray(img)


def save_gif(frames: Sequence[np.ndarray], path: str | Path, fps: int = 10) -> Path:
    """Writes frames as an animated GIF atomically (temp file then rename)."""
    if not frames:
        raise ValueError("save_gif needs at least one frame")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    tmp = path.with_suffix(path.suffix + ".tmp")
    images[0].save(
        tmp, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0
    )
    os.replace(tmp, path)
    return path
