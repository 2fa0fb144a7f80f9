"""Where the training set and batched sampling live on a mesh; the train and sampling functions stay the same."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh

from s2l_jax.parallel.distributed import global_rows, process_rows
from s2l_jax.parallel.mesh import DATA_AXIS, check_divisible, data_sharding, replicate, replicated_sharding

DATASET_LAYOUTS = ("auto", "replicated", "sharded")


def place_training_set(
    data_np: dict[str, np.ndarray],
    mesh: Mesh,
    layout: str = "auto",
) -> dict[str, jax.Array]:
    """The training windows on `mesh`: a full copy per device, or rows split over `data`.

    "auto" replicates on one process (every row stays usable) and splits rows across several, where each
    process keeps only its `process_rows` block. The train step samples global row indices either way.
    """
    if layout not in DATASET_LAYOUTS:
        raise ValueError(f"unknown mesh.dataset {layout!r}; valid: {DATASET_LAYOUTS}")
    pi, pc = jax.process_index(), jax.process_count()
    if layout == "replicated" or (layout == "auto" and pc == 1):
        if pc > 1:
            raise ValueError("mesh.dataset='replicated' is single-process only; use 'sharded' or 'auto'")
        return replicate(data_np, mesh)
    local_devices = sum(d.process_index == pi for d in mesh.devices.flat)
    num = next(iter(data_np.values())).shape[0]
    rows = process_rows(num, pi, pc, multiple_of=local_devices)
    return global_rows({k: v[rows] for k, v in data_np.items()}, mesh)


def place_for_training(
    state: Any, data_np: dict[str, np.ndarray], mesh: Mesh, batch_size: int, dataset: str = "auto"
) -> tuple[Any, dict[str, jax.Array]]:
    """(train state replicated on `mesh`, training set placed by `place_training_set`), after checking
    that `batch_size` splits over the `data` axis."""
    check_divisible(batch_size, mesh.shape[DATA_AXIS], "train.batch_size")
    return replicate(state, mesh), place_training_set(data_np, mesh, dataset)


def shard_decide(decide: Callable[..., Any], mesh: Mesh, batch_size: int) -> Callable[..., Any]:
    """`decide(obs (B, ...), ctx (B, ...), mask (B, ...), key)` (`policies.decision.make_decide`) with its
    B envs split over `data`.

    The key is replicated and every output keeps B leading, so outputs are split the same way. The
    function closes over its parameters, so build it with parameters already `replicate`d onto `mesh`.
    """
    check_divisible(batch_size, mesh.shape[DATA_AXIS], "number of envs")
    batch, rep = data_sharding(mesh), replicated_sharding(mesh)
    return jax.jit(decide, in_shardings=(batch, batch, batch, rep), out_shardings=batch)


def pad_rows(x: np.ndarray, multiple: int) -> np.ndarray:
    """`x` with its last row repeated until its leading axis is a multiple of `multiple`."""
    extra = -x.shape[0] % multiple
    return np.concatenate([x, np.repeat(x[-1:], extra, axis=0)]) if extra else x
