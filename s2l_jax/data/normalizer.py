"""Per-dimension affine normalizers (y = x·scale + offset) as pytrees, matching DP's LinearNormalizer."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import jax
import numpy as np
from flax import struct

RANGE_EPS = 1e-4  # DP's range_eps: dims whose data range is below this are treated as constant
_STATS = ("min", "max", "mean", "std")

ArrayLike = np.ndarray | jax.Array


@struct.dataclass
class Normalizer:
    """Affine map on the last axis, ``y = x * scale + offset``, plus the statistics it was fitted on.

    Fields are ``(D,)`` float32 arrays. ``input_*`` are the data statistics (per dimension) that DP keeps
    in ``params_dict.<field>.input_stats``; they are NaN where unknown (e.g. ``identity(D)``).
    """

    scale: ArrayLike
    offset: ArrayLike
    input_min: ArrayLike
    input_max: ArrayLike
    input_mean: ArrayLike
    input_std: ArrayLike

    @property
    def dim(self) -> int:
        return int(np.shape(self.scale)[-1])

    def normalize(self, x: ArrayLike) -> ArrayLike:
        """Maps data units to normalized units; broadcasts over leading axes (numpy or jax, jit-able)."""
        return x * self.scale + self.offset

    def unnormalize(self, y: ArrayLike) -> ArrayLike:
        """Inverse of ``normalize``."""
        return (y - self.offset) / self.scale

    def to_dict(self) -> dict[str, Any]:
        """DP-shaped nested dict of lists: ``{scale, offset, input_stats: {min, max, mean, std}}``."""
        as_list = lambda a: np.asarray(a, dtype=np.float32).tolist()
        stats = {k: as_list(getattr(self, f"input_{k}")) for k in _STATS}
        return {"scale": as_list(self.scale), "offset": as_list(self.offset), "input_stats": stats}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Normalizer:
        """Inverse of ``to_dict``; also takes DP's ``params_dict.<field>`` converted to numpy.

        Missing ``input_stats`` entries become NaN.
        """
        scale = _f32(d["scale"]).reshape(-1)
        offset = _f32(d["offset"]).reshape(-1)
        if scale.shape != offset.shape:
            raise ValueError(f"scale {scale.shape} and offset {offset.shape} differ in shape")
        stats = d.get("input_stats", {}) or {}
        unknown = np.full_like(scale, np.nan)
        fields = {f"input_{k}": _f32(stats[k]).reshape(-1) if k in stats else unknown for k in _STATS}
        return cls(scale=scale, offset=offset, **fields)


def _f32(x: Any) -> np.ndarray:
    return np.asarray(x, dtype=np.float32)


def _stats(data: ArrayLike) -> dict[str, np.ndarray]:
    """Per-dimension statistics over every axis but the last (float64; std with ddof=1 as torch's)."""
    x = np.asarray(data, dtype=np.float64)
    if x.ndim < 1 or x.shape[-1] == 0 or x.size == 0:
        raise ValueError(f"need data of shape (..., D) with at least one sample, got {x.shape}")
    x = x.reshape(-1, x.shape[-1])
    std = x.std(0, ddof=1 if len(x) > 1 else 0)
    return {"min": x.min(0), "max": x.max(0), "mean": x.mean(0), "std": std}


def _make(scale: np.ndarray, offset: np.ndarray, stats: Mapping[str, np.ndarray]) -> Normalizer:
    return Normalizer(
        scale=_f32(scale), offset=_f32(offset), **{f"input_{k}": _f32(stats[k]) for k in _STATS}
    )


def min_max(data: ArrayLike, out_range: tuple[float, float] = (-1.0, 1.0)) -> Normalizer:
    """Per-dimension min-max to ``out_range`` (DP ``mode='limits'``), fitted over all axes but the last.

    DP's rule for (near-)constant dims (range < ``RANGE_EPS``): scale 1 and an offset that maps the
    dim's minimum to the middle of ``out_range``, so constants become the mid value instead of blowing up.
    """
    lo, hi = out_range
    if not hi > lo:
        raise ValueError(f"out_range must be increasing, got {out_range}")
    s = _stats(data)
    data_range = s["max"] - s["min"]
    constant = data_range < RANGE_EPS
    scale = np.where(constant, 1.0, (hi - lo) / np.where(constant, 1.0, data_range))
    offset = np.where(constant, (hi + lo) / 2 - s["min"], lo - scale * s["min"])
    return _make(scale, offset, s)


def identity(dim: int | None = None, data: ArrayLike | None = None) -> Normalizer:
    """Scale 1, offset 0 over ``dim`` dims (or ``data.shape[-1]``); stats from ``data`` if given, else NaN."""
    if data is not None:
        s = _stats(data)
        if dim is not None and dim != len(s["min"]):
            raise ValueError(f"dim={dim} but data has {len(s['min'])} dims")
    elif dim is not None and dim > 0:
        s = dict.fromkeys(_STATS, np.full(dim, np.nan))
    else:
        raise ValueError("identity needs dim > 0 or data")
    d = len(s["min"])
    return _make(np.ones(d), np.zeros(d), s)


def global_abs_max(data: ArrayLike) -> Normalizer:
    """One scale ``1 / max|x|`` shared by all dims, no offset (DP's robomimic low-dim obs normalizer).

    All-zero data gets scale 1 rather than a division by zero.
    """
    s = _stats(data)
    max_abs = float(max(np.abs(s["min"]).max(), np.abs(s["max"]).max()))
    scale = np.full_like(s["min"], 1.0 / max_abs if max_abs > 0 else 1.0)
    return _make(scale, np.zeros_like(scale), s)


def concat(parts: Sequence[Normalizer]) -> Normalizer:
    """Stacks normalizers over consecutive dim ranges of the last axis, e.g. robomimic absolute actions:
    ``concat([min_max(a[..., :3]), identity(data=a[..., 3:])])`` (position min-max, rot6d+gripper as is).
    """
    if not parts:
        raise ValueError("concat needs at least one normalizer")
    fields = ("scale", "offset", *(f"input_{k}" for k in _STATS))
    joined = {f: np.concatenate([np.asarray(getattr(p, f), np.float32) for p in parts]) for f in fields}
    return Normalizer(**joined)
