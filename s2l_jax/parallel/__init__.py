"""Data parallelism on a `jax.sharding.Mesh`: the `data` axis, multi-host start-up and sharded placement."""

from s2l_jax.parallel.distributed import (
    cluster_kind,
    global_rows,
    initialize_from_env,
    process_rows,
)
from s2l_jax.parallel.mesh import (
    DATA_AXIS,
    check_divisible,
    data_sharding,
    make_mesh,
    mesh_from_config,
    replicate,
    replicated_sharding,
    shard_rows,
)
from s2l_jax.parallel.placement import (
    place_for_training,
    place_training_set,
    shard_decide,
    shard_decide_padded,
)

__all__ = [
    "DATA_AXIS",
    "check_divisible",
    "cluster_kind",
    "data_sharding",
    "global_rows",
    "initialize_from_env",
    "make_mesh",
    "mesh_from_config",
    "place_for_training",
    "place_training_set",
    "process_rows",
    "replicate",
    "replicated_sharding",
    "shard_decide",
    "shard_decide_padded",
    "shard_rows",
]
