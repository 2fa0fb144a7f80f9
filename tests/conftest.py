"""Shared fixtures: a tiny Push-T demo store written the same way the collectors write theirs.

The suite shares one XLA compilation cache, in a fresh temporary folder per run (so every run starts cold,
as CI does), subprocesses included: many tests jit the same computations through new closures, which the
in-memory cache misses and the on-disk one, keyed by the compiled program, hits. A JAX_COMPILATION_CACHE_DIR
set by the caller is used (and kept) instead.

The suite also compiles at XLA's backend optimization level 0 (unless XLA_FLAGS already sets a level): it is
compile-bound, since most tests run tiny programs once, and level 0 cuts its CPU time by about a quarter.
Numbers differ from the default level's only in float rounding, and every comparison in the suite is between
programs compiled the same way or within a tolerance.
"""

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

_OWN_CACHE = "JAX_COMPILATION_CACHE_DIR" not in os.environ
if _OWN_CACHE:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="s2l_jax_tests_xla_cache_")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_backend_optimization_level=0".strip()

import jax  # noqa: E402  (after the cache settings above, which jax reads when imported)
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from s2l_jax.data.replay_store import ReplayWriter  # noqa: E402
from s2l_jax.envs.pusht import PushTEnv  # noqa: E402

assert jax.config.jax_compilation_cache_dir == os.environ["JAX_COMPILATION_CACHE_DIR"]

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    """`python -m experiments ARGS` from the repo root on the CPU, as a user types it (no S2L_TRACEBACK)."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop("S2L_TRACEBACK", None)
    return subprocess.run(
        [sys.executable, "-m", "experiments", *args], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=timeout,
    )  # fmt: skip


def pytest_unconfigure(config):
    if _OWN_CACHE:
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)


def write_circle_demos(path, num_episodes: int = 3, length: int = 30) -> str:
    """Episodes of an agent circling the goal; deterministic, so tests can assert exact numbers."""
    with ReplayWriter(path) as writer:
        for seed in range(num_episodes):
            env = PushTEnv()
            env.reset(seed=seed)
            acts, states, kps = [], [], []
            for t in range(length):
                a = np.array([256 + 100 * np.cos(t / 5 + seed), 256 + 100 * np.sin(t / 5)])
                states.append(env.get_state())
                kps.append(env.observation()[:18].reshape(9, 2))
                acts.append(a)
                env.step(a)
            episode = {
                "action": np.array(acts, np.float32),
                "state": np.array(states, np.float32),
                "keypoint": np.array(kps, np.float32),
                "n_contacts": np.zeros((length, 1), np.float32),
            }
            writer.append(episode, {"seed": seed, "success": False, "score": 0.0, "source": "test"})
    return str(path)


@pytest.fixture
def circle_demos(tmp_path):
    return write_circle_demos(tmp_path / "demos.zarr")
