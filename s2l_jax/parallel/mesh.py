"""A 1-D device mesh with a `data` axis: batches are split along it, parameters are replicated over it."""

from __future__ import annotations

from typing import Any

import jax
import ml_collections
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

DATA_AXIS = "data"


def make_mesh(num_devices: int = -1, devices: list[jax.Device] | None = None) -> Mesh:
    """A mesh over the first `num_devices` of `devices` (default: all global devices; -1 = all of them).

    With several processes the mesh must span every device, so that each process feeds its own devices.
    """
    devices = list(jax.devices() if devices is None else devices)
    n = len(devices) if num_devices == -1 else num_devices
    if not 1 <= n <= len(devices):
        raise ValueError(f"mesh.data={num_devices} asks for {n} devices but {len(devices)} are available")
    if jax.process_count() > 1 and n != len(devices):
        raise ValueError(f"with {jax.process_count()} processes mesh.data must be -1 (all devices), got {n}")
    return Mesh(np.array(devices[:n]), (DATA_AXIS,))


def mesh_from_config(config: ml_collections.ConfigDict) -> Mesh | None:
    """The mesh `config.mesh` asks for, or None when the field is absent or `mesh.enabled` is False."""
    mcfg = config.get("mesh", None)
    if mcfg is None or not mcfg.get("enabled", False):
        return None
    return make_mesh(mcfg.get("data", -1))


def data_sharding(mesh: Mesh) -> NamedSharding:
    """Leading axis split over `data`, the rest replicated."""
    return NamedSharding(mesh, P(DATA_AXIS))


def replicated_sharding(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def check_divisible(size: int, num_shards: int, what: str) -> None:
    """Raises a ValueError naming `what` unless `size` splits evenly into `num_shards` equal shards."""
    if size % num_shards:
        lower, upper = (size // num_shards) * num_shards, -(-size // num_shards) * num_shards
        raise ValueError(
            f"{what}={size} is not divisible by the {num_shards} devices of the mesh's '{DATA_AXIS}' axis; "
            f"use a multiple of {num_shards} (e.g. {lower or upper} or {upper}) or set mesh.data to a "
            f"device count that divides {size}"
        )


def replicate(tree: Any, mesh: Mesh) -> Any:
    """Every leaf copied to every device of `mesh` (parameters, optimizer state, small datasets)."""
    return jax.device_put(tree, replicated_sharding(mesh))


def shard_rows(tree: Any, mesh: Mesh, what: str = "leading axis") -> Any:
    """Every leaf split along its leading axis over `data` (from host or device data of one process)."""
    n = mesh.shape[DATA_AXIS]
    for leaf in jax.tree.leaves(tree):
        check_divisible(int(np.shape(leaf)[0]), n, what)
    return jax.device_put(tree, data_sharding(mesh))
