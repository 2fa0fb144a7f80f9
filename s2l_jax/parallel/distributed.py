"""Multi-host start-up and per-process data: `jax.distributed` from the launcher's environment variables."""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh

from s2l_jax.parallel.mesh import data_sharding

# Explicit coordinates; jax itself reads only JAX_COORDINATOR_ADDRESS, so the other two are parsed here.
EXPLICIT_VARS = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
# Launchers whose variables `jax.distributed.initialize()` reads by itself, with their process-count variable.
AUTO_DETECTED = {
    "slurm": (("SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_PROCID", "SLURM_LOCALID"), "SLURM_NTASKS"),
    "ompi": (("OMPI_MCA_orte_hnp_uri", "OMPI_COMM_WORLD_RANK"), "OMPI_COMM_WORLD_SIZE"),
}


def cluster_kind(environ: Mapping[str, str]) -> str | None:
    """ "explicit", "slurm" or "ompi" when `environ` describes a job of more than one process, else None.

    One-process launches (a plain `python`, `srun -n 1`) return None, so they run exactly as without a
    launcher.
    """
    if all(v in environ for v in EXPLICIT_VARS):
        return "explicit" if int(environ["JAX_NUM_PROCESSES"]) > 1 else None
    for kind, (required, count_var) in AUTO_DETECTED.items():
        if all(v in environ for v in (*required, count_var)) and int(environ[count_var]) > 1:
            return kind
    return None


def initialize_from_env(environ: Mapping[str, str] | None = None) -> bool:
    """Calls `jax.distributed.initialize` when the environment describes a multi-process job.

    Must run before any JAX computation. Returns True if it initialized, False for a single process.
    """
    environ = os.environ if environ is None else environ
    kind = cluster_kind(environ)
    if kind is None:
        return False
    if kind == "explicit":
        jax.distributed.initialize(
            coordinator_address=environ["JAX_COORDINATOR_ADDRESS"],
            num_processes=int(environ["JAX_NUM_PROCESSES"]),
            process_id=int(environ["JAX_PROCESS_ID"]),
        )
    else:
        jax.distributed.initialize(cluster_detection_method=kind)
    return True


def process_rows(num_rows: int, process_index: int, process_count: int, multiple_of: int = 1) -> slice:
    """The contiguous block of rows process `process_index` loads: equal blocks, a multiple of `multiple_of`.

    Every process must contribute the same number of rows to a global array split over the `data` axis,
    and that number must split over its local devices, so up to `process_count · multiple_of − 1` trailing
    rows are left out.
    """
    if not 0 <= process_index < process_count:
        raise ValueError(f"process_index {process_index} is outside [0, {process_count})")
    per = (num_rows // process_count) // multiple_of * multiple_of
    if per == 0:
        raise ValueError(
            f"{num_rows} rows cannot give each of {process_count} processes a multiple of {multiple_of} rows"
        )
    return slice(process_index * per, (process_index + 1) * per)


def global_rows(local_tree: Any, mesh: Mesh) -> Any:
    """Global arrays split along `data` whose rows are the processes' local rows, in process order."""
    sharding = data_sharding(mesh)
    return jax.tree.map(lambda x: jax.make_array_from_process_local_data(sharding, np.asarray(x)), local_tree)
