"""Data parallelism on a `jax.sharding.Mesh`: the `data` axis, multi-host start-up and sharded placement."""

from s2l_jax.parallel.distributed import (
    cluster_kind,
    global_rows,
    initialize_from_env,
    process_rows,
)
from s2l_jax.parallel.host import host_mesh, largest_divisor, usable_cores, use_cpu_cores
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
    pad_rows,
    place_for_training,
    place_training_set,
    shard_decide,
)

__all__ = [
    "DATA_AXIS",
    "check_divisible",
    "cluster_kind",
    "data_sharding",
    "global_rows",
    "host_mesh",
    "initialize_from_env",
    "largest_divisor",
    "make_mesh",
    "mesh_from_config",
    "pad_rows",
    "place_for_training",
    "place_training_set",
    "process_rows",
    "replicate",
    "replicated_sharding",
    "shard_decide",
    "shard_rows",
    "usable_cores",
    "use_cpu_cores",
]
