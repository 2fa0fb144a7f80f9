"""Push-T geometry in JAX: keypoints and the exact coverage of the goal T by the block (jit/vmap-able).

The coverage is the area of the intersection of convex polygons by Green's theorem: the boundary of
P ∩ Q is made of the pieces of P's edges inside Q and of Q's edges inside P, each piece found by clipping
the edge's parameter interval against the other polygon's half-planes, and the area is ½ Σ cross(p0, p1)
over the pieces. No vertex lists to compact, so every shape is static.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from s2l_jax.envs import pusht_geometry as geom


def _ccw_rect(vertices: np.ndarray) -> np.ndarray:
    lo, hi = vertices.min(0), vertices.max(0)
    return np.array([(lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])])


# The T's two boxes, counter-clockwise, block-local pixels: (2, 4, 2).
T_RECTS = np.stack([_ccw_rect(v) for v in geom.T_POLYGONS])
LOCAL_KEYPOINTS = np.asarray(geom.LOCAL_KEYPOINTS, np.float32)


def rotate(angle: jax.Array, points_Px2: jax.Array) -> jax.Array:
    """Points rotated counter-clockwise by `angle` about the origin."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack(
        [c * points_Px2[..., 0] - s * points_Px2[..., 1], s * points_Px2[..., 0] + c * points_Px2[..., 1]], -1
    )


def to_world(points_Px2: jax.Array, pose_3: jax.Array) -> jax.Array:
    """Body-frame points at block pose (x, y, angle)."""
    return rotate(pose_3[2], points_Px2) + pose_3[:2]


def keypoints(pose_3: jax.Array) -> jax.Array:
    """DP's 9 world keypoints (9, 2) of the block at `pose_3`."""
    return to_world(jnp.asarray(LOCAL_KEYPOINTS, pose_3.dtype), pose_3)


_SIN_TOL = 1e-6  # edges closer to parallel than this count as parallel
_DIST_TOL = 1e-3  # pixels: parallel edges closer than this count as collinear


def _cross(u: jax.Array, v: jax.Array) -> jax.Array:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _boundary_area(edge_poly_Vx2: jax.Array, clip_poly_Kx2: jax.Array, owner: bool) -> jax.Array:
    """½ Σ cross over the pieces of `edge_poly`'s edges that lie inside convex `clip_poly` (both ccw).

    An edge lying exactly on a clip edge is kept by the owner only, and only when both run the same way,
    so shared boundary is counted once and touching polygons add nothing.
    """
    a = edge_poly_Vx2
    d = jnp.roll(edge_poly_Vx2, -1, axis=0) - a  # (V, 2)
    q = clip_poly_Kx2
    e = jnp.roll(clip_poly_Kx2, -1, axis=0) - q  # (K, 2)
    # f(t) = cross(e_k, a_v + t d_v − q_k) >= 0 means inside half-plane k.
    f0 = _cross(e[None], a[:, None] - q[None])  # (V, K)
    df = _cross(e[None], d[:, None])
    # Tolerances instead of exact zero tests: XLA may fuse the products differently under jit, so a
    # mathematically collinear pair of edges gives residuals of a few ulps.
    e_len = jnp.linalg.norm(e, axis=-1)[None]
    d_len = jnp.linalg.norm(d, axis=-1)[:, None]
    parallel = jnp.abs(df) <= _SIN_TOL * e_len * d_len
    on_line = jnp.abs(f0) <= _DIST_TOL * e_len
    safe = jnp.where(parallel, 1.0, df)
    t_cut = -f0 / safe
    lo = jnp.max(jnp.where(~parallel & (df > 0), t_cut, 0.0), axis=1).clip(0.0, 1.0)
    hi = jnp.min(jnp.where(~parallel & (df < 0), t_cut, 1.0), axis=1).clip(0.0, 1.0)
    same_way = jnp.sum(e[None] * d[:, None], -1) > 0
    on_line_ok = same_way if owner else jnp.zeros_like(same_way)
    parallel_out = parallel & jnp.where(on_line, ~on_line_ok, f0 < 0)
    keep = (hi > lo) & ~jnp.any(parallel_out, axis=1)
    p0, p1 = a + lo[:, None] * d, a + hi[:, None] * d
    return 0.5 * jnp.sum(jnp.where(keep, _cross(p0, p1), 0.0))


def convex_intersection_area(p_Vx2: jax.Array, q_Kx2: jax.Array) -> jax.Array:
    """Area of P ∩ Q for convex, counter-clockwise polygons P and Q."""
    return _boundary_area(p_Vx2, q_Kx2, owner=True) + _boundary_area(q_Kx2, p_Vx2, owner=False)


def t_rects(pose_3: jax.Array) -> jax.Array:
    """The block's two boxes (2, 4, 2) in the world at `pose_3`, counter-clockwise."""
    return jax.vmap(lambda r: to_world(r, pose_3))(jnp.asarray(T_RECTS, pose_3.dtype))


def coverage(pose_3: jax.Array) -> jax.Array:
    """area(goal T ∩ block T) / area(T), like `pusht_geometry.coverage` (float32: |error| ≲ 1e-5)."""
    goal = jnp.asarray(geom.GOAL_POSE, pose_3.dtype)
    # Coordinates relative to the goal's origin keep the cross products small, which saves precision.
    rel = pose_3.at[:2].add(-goal[:2])
    block = t_rects(rel)
    target = t_rects(goal.at[:2].set(0.0))
    areas = jax.vmap(lambda g: jax.vmap(lambda b: convex_intersection_area(b, g))(block))(target)
    return jnp.sum(areas) / geom.T_AREA


def reward_from_coverage(cov: jax.Array) -> jax.Array:
    """DP's reward: clip(coverage / 0.95, 0, 1)."""
    return jnp.clip(cov / geom.SUCCESS_THRESHOLD, 0.0, 1.0)
