"""The CPU's cores as JAX devices: each host-env decision's batch split over them.

XLA:CPU runs the small matmuls of one decision (a few dozen envs' chunks) on about one core; with one JAX
CPU device per core and the envs split over them, each core runs its share (the cpu teacher's batch-50
decision 1.7x faster on 2 cores; benchmarks/bench_host_devices.py). Training batches are not split: their
matmuls already use every core, and a split measured no faster. `use_cpu_cores` asks for the devices (the
entrypoint calls it before JAX starts; later it changes nothing); `host_mesh(rows)` is the mesh a batch
of `rows` splits over.

A batch is only ever split evenly, over the largest device count that divides it, so every row draws the
random numbers it would draw on one device: results differ from a one-device run by float rounding only.
"""

from __future__ import annotations

import functools
import os

import jax
from jax.sharding import Mesh

from s2l_jax.parallel.mesh import make_mesh


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity, else the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def use_cpu_cores() -> int | None:
    """One JAX CPU device per usable core, unless JAX_NUM_CPU_DEVICES or XLA_FLAGS' device count says
    otherwise, if JAX has not computed anything yet. Returns the count it set (None: left alone)."""
    # either setting chooses the count itself (JAX_NUM_CPU_DEVICES=1: one device, as JAX's default)
    if "JAX_NUM_CPU_DEVICES" in os.environ or "xla_force_host_platform_device_count" in os.environ.get(
        "XLA_FLAGS", ""
    ):
        return None
    n = usable_cores()
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # JAX has started: its devices are fixed
        return None
    return n


def largest_divisor(rows: int, at_most: int) -> int:
    """The largest d <= at_most that divides rows (1 when rows < 1)."""
    return max((d for d in range(1, min(at_most, rows) + 1) if rows % d == 0), default=1)


def host_mesh(rows: int) -> Mesh | None:
    """The mesh a batch of `rows` is split over when JAX computes on the CPU: its largest even split
    over this process's CPU devices. None on accelerators, with one CPU device, several processes, or
    when no split of more than one device divides `rows`."""
    if jax.default_backend() != "cpu" or jax.process_count() > 1:
        return None
    n = largest_divisor(rows, jax.local_device_count())
    return _mesh(n) if n > 1 else None


@functools.cache
def _mesh(n: int) -> Mesh:
    return make_mesh(n)
