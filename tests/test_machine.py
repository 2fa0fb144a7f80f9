"""Stage clocks and the machine record that pipeline reports carry."""

import os
import time

import jax

from s2l_jax.io.machine import StageClock, cpu_seconds, machine_info, usable_cores


def _busy(seconds: float) -> None:
    """Spins until both `seconds` of wall time and `seconds` of this process's CPU time have passed (on
    CPU time alone, other threads of the process, e.g. XLA's, could end the loop sooner in wall time)."""
    wall0, cpu0 = time.perf_counter(), time.process_time()
    while time.perf_counter() - wall0 < seconds or time.process_time() - cpu0 < seconds:
        pass


def test_stage_clock_adds_up_wall_and_cpu_per_stage():
    clock = StageClock()
    with clock("busy"):
        _busy(0.2)
    with clock("idle"):
        time.sleep(0.2)
    with clock("busy"):  # a stage timed again adds to its total
        _busy(0.1)
    assert set(clock.wall) == set(clock.cpu) == {"busy", "idle"}
    # a busy loop burns CPU for its whole wall time; sleeping burns (almost) none
    assert clock.cpu["busy"] >= 0.3 and clock.wall["busy"] >= 0.3
    assert clock.wall["idle"] >= 0.2 and clock.cpu["idle"] < 0.1


def test_stage_clock_keeps_the_time_of_a_stage_that_raised():
    clock = StageClock()
    try:
        with clock("failed"):
            time.sleep(0.05)
            raise RuntimeError("stage failed")
    except RuntimeError:
        pass
    assert clock.wall["failed"] >= 0.05


def test_cpu_seconds_grow_with_work():
    before = cpu_seconds()
    _busy(0.1)
    assert cpu_seconds() - before >= 0.1


def test_machine_info_names_this_machine():
    info = machine_info()
    assert info["backend"] == jax.default_backend()
    assert info["devices"] == [d.device_kind for d in jax.devices()]
    assert 1 <= info["cores"] == usable_cores() <= (os.cpu_count() or 1)
    assert info["cpu"] and info["jax"] == jax.__version__
