"""What a result was measured on, and how much CPU time it took: reports from different machines compare
only with these (the same job's wall time differed 1.5-1.7x between two 2-core machines of one kind)."""

from __future__ import annotations

import contextlib
import datetime
import os
import platform
import resource
import time
from collections.abc import Iterator
from typing import Any

import jax


def cpu_model() -> str:
    """The CPU's model name (Linux /proc/cpuinfo; else platform.processor(), which may be empty)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask where the OS has one, else os.cpu_count())."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def machine_info() -> dict[str, Any]:
    """The CPU, its usable cores, the JAX backend and devices, and the package versions."""
    devices = jax.devices()
    return {
        "cpu": cpu_model(),
        "cores": usable_cores(),
        "backend": jax.default_backend(),
        "devices": [d.device_kind for d in devices],
        "python": platform.python_version(),
        "jax": jax.__version__,
    }


def cpu_seconds() -> float:
    """User + system CPU seconds of this process and of its children that have ended (worker pools)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


class StageClock:
    """Wall and CPU seconds per named stage; a stage timed again adds to its total.

    clock = StageClock()
    with clock("teacher"):
        ...
    clock.wall["teacher"], clock.cpu["teacher"]

    `started` (UTC, ISO 8601) names the clock's invocation in a report's stage history.
    """

    def __init__(self) -> None:
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self.started = datetime.datetime.now(datetime.UTC).isoformat(timespec="microseconds")

    @contextlib.contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        wall0, cpu0 = time.time(), cpu_seconds()
        try:
            yield
        finally:
            self.wall[name] = self.wall.get(name, 0.0) + time.time() - wall0
            self.cpu[name] = self.cpu.get(name, 0.0) + cpu_seconds() - cpu0
