"""Push-T geometry: the T block's polygons, its keypoints, the goal pose and the coverage reward."""

from __future__ import annotations

import numpy as np
import shapely.geometry as sg

WINDOW_SIZE = 512
GOAL_POSE = np.array([256.0, 256.0, np.pi / 4])
SUCCESS_THRESHOLD = 0.95
AGENT_RADIUS = 15.0

# The T in its body frame (pixels): a 120x30 bar on top of a 30x90 stem, DP's `add_tee` with scale 30.
_S = 30.0
BAR_VERTICES = np.array([(-2 * _S, _S), (2 * _S, _S), (2 * _S, 0.0), (-2 * _S, 0.0)])
STEM_VERTICES = np.array([(-_S / 2, _S), (-_S / 2, 4 * _S), (_S / 2, 4 * _S), (_S / 2, _S)])
T_POLYGONS = (BAR_VERTICES, STEM_VERTICES)
# DP sets the centre of gravity to the mean of the two boxes' centroids (not the area-weighted one).
T_CENTER_OF_GRAVITY = np.array([0.0, 45.0])
T_AREA = 120.0 * 30.0 + 30.0 * 90.0

# DP's 9 keypoints (farthest-point sampling on the rasterised T), block-local pixels.
LOCAL_KEYPOINTS = np.array(
    [
        (9.27, 90.04),
        (-60.98, -1.19),
        (60.91, -1.39),
        (-0.27, 25.54),
        (-14.06, 122.82),
        (39.00, 32.86),
        (-39.97, 32.73),
        (-16.82, 62.86),
        (23.54, -1.70),
    ]
)


def rotation(angle: float | np.ndarray) -> np.ndarray:
    """2x2 (or ...x2x2) counter-clockwise rotation matrices."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def local_to_world(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Maps body-frame points (..., P, 2) to the world for block poses (..., 3) = (x, y, angle)."""
    pose = np.asarray(pose, dtype=np.float64)
    rot = rotation(pose[..., 2])
    return np.einsum("...ij,...pj->...pi", rot, points) + pose[..., None, :2]


def keypoints(pose: np.ndarray) -> np.ndarray:
    """World keypoints (..., 9, 2) of the block at `pose` (..., 3)."""
    return local_to_world(LOCAL_KEYPOINTS, pose)


def t_polygons(pose: np.ndarray) -> list[sg.Polygon]:
    """The block's two boxes at `pose` as shapely polygons."""
    return [sg.Polygon(local_to_world(v, pose)) for v in T_POLYGONS]


_GOAL_POLYGONS = t_polygons(GOAL_POSE)


def coverage(pose: np.ndarray) -> float:
    """Fraction of the goal T's area covered by the block at `pose`.

    The two boxes of each T have disjoint interiors, so the intersection area is the sum of the four
    pairwise intersections; this equals DP's MultiPolygon computation without building invalid geometry.
    """
    block = t_polygons(pose)
    inter = sum(g.intersection(b).area for g in _GOAL_POLYGONS for b in block)
    return float(inter / T_AREA)


def reward_from_coverage(cov: float) -> float:
    """DP's reward: coverage normalised by the success threshold, clipped to [0, 1]."""
    return float(np.clip(cov / SUCCESS_THRESHOLD, 0.0, 1.0))
