"""One process of a 2-process CPU job (2 fake devices each) checking the multi-host train path.

Launched twice by tests/test_parallel.py with JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID
set; each process feeds only its half of the training rows. Process 0 prints a JSON of measured numbers.
"""

import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's s2l_jax, not an installed one
os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
os.environ["JAX_PLATFORMS"] = "cpu"

from s2l_jax.parallel import initialize_from_env

initialized = initialize_from_env()

import jax  # noqa: E402
import numpy as np  # noqa: E402

from experiments.configs import pusht_teacher  # noqa: E402
from s2l_jax.data.normalizer import min_max  # noqa: E402
from s2l_jax.parallel import data_sharding, make_mesh, place_for_training  # noqa: E402
from s2l_jax.policies.diffusion_policy import make_policy  # noqa: E402
from s2l_jax.train.state import init_train_state, make_optimizer, make_train_steps  # noqa: E402


def _local(x) -> np.ndarray:
    return np.asarray(x.addressable_shards[0].data)  # a replicated global array's copy on this process


def main() -> None:
    c = pusht_teacher.get_config("smoke")
    ones = lambda d: min_max(np.stack([np.zeros(d), np.ones(d)]))
    policy = make_policy(c, ones(20), ones(2))
    rng = np.random.default_rng(0)  # every process builds the same rows and keeps its own block
    data_np = {
        "obs": rng.uniform(-1, 1, (64, 2, 20)).astype(np.float32),
        "action": rng.uniform(-1, 1, (64, 16, 2)).astype(np.float32),
    }
    tx = make_optimizer(c.train, c.train.num_steps)
    state0 = init_train_state(jax.jit(policy.init_params)(jax.random.key(0)), tx)
    key = jax.random.key(1)
    local = jax.local_devices()[0]
    ref_data = jax.device_put(data_np, local)
    ref_state, ref_m = make_train_steps(policy.loss, tx, ref_data, 8, 5)(jax.device_put(state0, local), key)

    mesh = make_mesh(-1)
    state, data = place_for_training(state0, data_np, mesh, 8)
    new, m = make_train_steps(policy.loss, tx, data, 8, 5, batch_sharding=data_sharding(mesh))(state, key)
    diff = max(
        float(np.max(np.abs(np.asarray(a) - _local(b))))
        for a, b in zip(jax.tree.leaves(ref_state.params), jax.tree.leaves(new.params), strict=True)
    )
    out = {
        "initialized": initialized,
        "process_index": jax.process_index(),
        "process_count": jax.process_count(),
        "global_devices": jax.device_count(),
        "local_devices": jax.local_device_count(),
        "data_rows_global": int(data["obs"].shape[0]),
        "data_rows_local": sum(s.data.shape[0] for s in data["obs"].addressable_shards),
        "params_max_diff": diff,
        "param_change": max(
            float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
            for a, b in zip(jax.tree.leaves(ref_state.params), jax.tree.leaves(state0.params), strict=True)
        ),
        "loss": [float(ref_m["loss"]), float(_local(m["loss"]))],
    }
    if jax.process_index() == 0:
        print("\n" + json.dumps(out), flush=True)
    jax.distributed.shutdown()


if __name__ == "__main__":
    main()
