"""Push-T contact faces and the quasi-static push model: which lever each face offers and what a push does."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import shapely.geometry as sg

from s2l_jax.envs import pusht_geometry as geom

MOMENT = 3000.0  # the block's moment of inertia (mass 1), DP's value
COG = geom.T_CENTER_OF_GRAVITY
R_AGENT = geom.AGENT_RADIUS


@dataclasses.dataclass(frozen=True)
class Segment:
    """A family of pushes the agent can make, in the block's body frame, parametrised by u ∈ [0, 1].

    A *face* segment slides the contact point from `p0` to `p1` along a face with a fixed inward
    normal `n0`; `span` is the face's whole tangential extent (wider than the contact range), used to
    tell whether the agent stands in front of it. A *vertex* segment keeps the contact at the convex
    corner `p0` and turns the push direction from `n0` to `n1` (frictionless: the contact normal is
    whatever direction the agent's circle pushes the corner from), which gives diagonal pushes.
    """

    name: str
    p0: tuple[float, float]
    p1: tuple[float, float]
    n0: tuple[float, float]
    n1: tuple[float, float]
    span: tuple[float, float] = (0.0, 0.0)

    @property
    def is_vertex(self) -> bool:
        return self.p0 == self.p1

    @functools.cached_property
    def grid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, normal, lever) on the fixed search grid; constant in the body frame, so computed once."""
        return _GRID, self.normal(_GRID), self.lever(_GRID)

    def point(self, u: float | np.ndarray) -> np.ndarray:
        """Contact point(s) at fraction u."""
        u = np.asarray(u, dtype=np.float64)[..., None]
        return (1 - u) * np.asarray(self.p0) + u * np.asarray(self.p1)

    def normal(self, u: float | np.ndarray) -> np.ndarray:
        """Inward push direction(s) at fraction u (unit)."""
        a0 = np.arctan2(self.n0[1], self.n0[0])
        da = (np.arctan2(self.n1[1], self.n1[0]) - a0 + np.pi) % (2 * np.pi) - np.pi
        a = a0 + np.asarray(u, dtype=np.float64) * da
        return np.stack([np.cos(a), np.sin(a)], -1)

    def lever(self, u: float | np.ndarray) -> np.ndarray:
        """(c − CoG) × n: the rotation a unit push at fraction u imparts, times the moment."""
        c, n = self.point(u) - COG, self.normal(u)
        return c[..., 0] * n[..., 1] - c[..., 1] * n[..., 0]


def _face(name, p0, p1, n, span):
    return Segment(name, p0, p1, n, n, span)


def _vertex(name, v, n0, n1):
    return Segment(name, v, v, n0, n1)


_GRID = np.linspace(0.0, 1.0, 41)
_D = 0.2  # keep vertex pushes off the exact face normals, which the face segments already cover
# Contact ranges stay a few px inside each face so the agent's circle doesn't roll off a corner, and
# out of the concave corners between bar top and stem where a radius-15 circle cannot reach the face.
SEGMENTS: tuple[Segment, ...] = (
    _face("bottom", (-54.0, 0.0), (54.0, 0.0), (0.0, 1.0), (-60.0, 60.0)),
    _face("stem_end", (-11.0, 120.0), (11.0, 120.0), (0.0, -1.0), (-15.0, 15.0)),
    _face("bar_top_right", (33.0, 30.0), (56.0, 30.0), (0.0, -1.0), (30.0, 60.0)),
    _face("bar_top_left", (-56.0, 30.0), (-33.0, 30.0), (0.0, -1.0), (-60.0, -30.0)),
    _face("bar_end_right", (60.0, 4.0), (60.0, 26.0), (-1.0, 0.0), (0.0, 30.0)),
    _face("bar_end_left", (-60.0, 4.0), (-60.0, 26.0), (1.0, 0.0), (0.0, 30.0)),
    _face("stem_right", (15.0, 47.0), (15.0, 116.0), (-1.0, 0.0), (45.0, 120.0)),
    _face("stem_left", (-15.0, 47.0), (-15.0, 116.0), (1.0, 0.0), (45.0, 120.0)),
    _vertex("corner_bottom_right", (60.0, 0.0), (-np.cos(_D), np.sin(_D)), (-np.sin(_D), np.cos(_D))),
    _vertex("corner_bottom_left", (-60.0, 0.0), (np.cos(_D), np.sin(_D)), (np.sin(_D), np.cos(_D))),
    _vertex("corner_top_right", (60.0, 30.0), (-np.cos(_D), -np.sin(_D)), (-np.sin(_D), -np.cos(_D))),
    _vertex("corner_top_left", (-60.0, 30.0), (np.cos(_D), -np.sin(_D)), (np.sin(_D), -np.cos(_D))),
    _vertex("corner_stem_right", (15.0, 120.0), (-np.cos(_D), -np.sin(_D)), (-np.sin(_D), -np.cos(_D))),
    _vertex("corner_stem_left", (-15.0, 120.0), (np.cos(_D), -np.sin(_D)), (np.sin(_D), -np.cos(_D))),
)
FACE_NAMES = tuple(s.name for s in SEGMENTS)

BODY_T = sg.Polygon([(-60, 0), (60, 0), (60, 30), (15, 30), (15, 120), (-15, 120), (-15, 30), (-60, 30)])


def push_twist(normal: np.ndarray, lever: float) -> np.ndarray:
    """Body-frame twist (dx, dy, dθ) per px of agent travel for a frictionless quasi-static push.

    The contact impulse j along n makes the contact point's normal velocity match the agent's:
    j (1/m + l²/I) = v, so the CoG moves j·n and the block turns j·l/I.
    """
    scale = 1.0 / (1.0 + lever**2 / MOMENT)
    return np.array([normal[0] * scale, normal[1] * scale, lever / MOMENT * scale])


def best_lever(seg: Segment, err: np.ndarray, rho: float) -> tuple[float, float, float]:
    """The push in `seg` whose direction best matches the pose error.

    `err` is the body-frame (dx, dy, dθ) error of the CoG; the metric weighs rotation by ρ² (ρ px per
    radian). Returns (u, fit, push): fit ∈ [0, 1] is the squared cosine between the error and the
    push's twist (0 if the push would make things worse), push the least-squares agent travel (px).
    On a face the fit (a + b·l)² / (1 + c·l²) has one stationary point, l = I·dθ/(t·n), so the optimum
    is that lever or a range end; on a vertex a fixed grid over the cone is refined by a parabola.
    Both are deterministic and continuous in the error wherever the maximiser is unique.
    """
    norm2 = float(err[0] ** 2 + err[1] ** 2 + rho**2 * err[2] ** 2) + 1e-9
    if seg.is_vertex:
        us, n, lev = seg.grid
    else:
        l0, l1 = float(seg.lever(0.0)), float(seg.lever(1.0))
        a = float(err[0] * seg.n0[0] + err[1] * seg.n0[1])
        us = np.array([0.0, 1.0])
        if abs(a) > 1e-9:
            lev = MOMENT * float(err[2]) / a
            us = np.append(us, np.clip((lev - l0) / (l1 - l0), 0.0, 1.0))
        n, lev = np.repeat(np.asarray(seg.n0)[None], len(us), 0), l0 + us * (l1 - l0)
    gain = n @ err[:2] + rho**2 * err[2] * lev / MOMENT
    denom = 1.0 + rho**2 * lev**2 / MOMENT**2
    fit = np.where(gain > 0, gain**2 / denom / norm2, 0.0)
    k = int(np.argmax(fit))
    u = float(us[k])
    if seg.is_vertex and 0 < k < len(us) - 1 and fit[k] > 0:
        f0, f1, f2 = fit[k - 1], fit[k], fit[k + 1]
        curv = f0 - 2 * f1 + f2
        if curv < 0:
            u = float(np.clip(u + 0.5 * (f0 - f2) / curv * (us[1] - us[0]), 0.0, 1.0))
    n1, l1_ = seg.normal(u), float(seg.lever(u))
    g = float(n1 @ err[:2] + rho**2 * err[2] * l1_ / MOMENT)
    d = 1.0 + rho**2 * l1_**2 / MOMENT**2
    if g <= 0:
        return u, 0.0, 0.0
    return u, g**2 / d / norm2, g * (1.0 + l1_**2 / MOMENT) / d


def face_coords(seg: Segment, q_body: np.ndarray) -> tuple[float, float]:
    """(height outside the face along −n, tangential coordinate along p0→p1) of a face segment."""
    p0, p1, n = np.asarray(seg.p0), np.asarray(seg.p1), np.asarray(seg.n0)
    tang = (p1 - p0) / np.linalg.norm(p1 - p0)
    d = q_body - p0
    return float(-(d @ n)), float(d @ tang + p0 @ tang)
