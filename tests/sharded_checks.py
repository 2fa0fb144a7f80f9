"""Sharded-vs-single-device checks on 4 fake CPU devices; run as a script by tests/test_parallel.py.

Prints one JSON object of measured differences, so the test asserts numbers instead of trusting this file.
"""

import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's s2l_jax, not an installed one
os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4"
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np

from experiments.configs import pusht_teacher
from s2l_jax.data.normalizer import min_max
from s2l_jax.parallel import (
    DATA_AXIS,
    data_sharding,
    global_rows,
    make_mesh,
    place_training_set,
    replicate,
    shard_decide,
)
from s2l_jax.policies.decision import DecisionRule, make_decide
from s2l_jax.policies.diffusion_policy import make_policy
from s2l_jax.train.state import init_train_state, make_optimizer, make_train_steps


def _max_diff(a, b) -> float:
    return max(
        float(np.max(np.abs(np.asarray(x) - np.asarray(y))))
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


def _policy(config):
    obs_norm = min_max(np.stack([np.zeros(20), np.full(20, 512.0)]))
    act_norm = min_max(np.stack([np.zeros(2), np.full(2, 512.0)]))
    return make_policy(config, obs_norm, act_norm)


def train_checks(mesh, config) -> dict:
    policy = _policy(config)
    rng = np.random.default_rng(0)
    s = policy.spec
    data_np = {
        "obs": rng.uniform(-1, 1, (64, s.n_obs_steps, s.obs_dim)).astype(np.float32),
        "action": rng.uniform(-1, 1, (64, s.horizon, s.action_dim)).astype(np.float32),
    }
    tcfg = config.train
    tx = make_optimizer(tcfg, tcfg.num_steps)
    state0 = init_train_state(jax.jit(policy.init_params)(jax.random.key(1)), tx)
    key = jax.random.key(2)
    args = (policy.loss, tx)
    kw = {"batch_size": tcfg.batch_size, "steps_per_call": 5}

    def run(steps, state):
        for _ in range(2):
            state, metrics = steps(state, key)
        return state, metrics

    ref_state, ref_m = run(make_train_steps(*args, jax.tree.map(jnp.asarray, data_np), **kw), state0)
    out = {}
    for layout in ("sharded",):  # the loop check below covers "replicated" (what "auto" picks here)
        data = place_training_set(data_np, mesh, layout)
        steps = make_train_steps(*args, data, batch_sharding=data_sharding(mesh), **kw)
        compiled = jax.jit(steps).lower(replicate(state0, mesh), key).compile()
        state, m = run(compiled, replicate(state0, mesh))
        hlo = compiled.as_text()
        out[layout] = {
            "params_max_diff": _max_diff(ref_state.params, state.params),
            "ema_max_diff": _max_diff(ref_state.ema_params, state.ema_params),
            "loss": [float(ref_m["loss"]), float(m["loss"])],
            "grad_norm": [float(ref_m["grad_norm"]), float(m["grad_norm"])],
            "step": int(state.step),
            "params_replicated": all(x.sharding.is_fully_replicated for x in jax.tree.leaves(state.params)),
            "data_shard_rows": sorted({sh.data.shape[0] for sh in data["obs"].addressable_shards}),
            "hlo_has_all_reduce": "all-reduce" in hlo,
            "param_change": _max_diff(state0.params, state.params),
        }
    return out


def sampling_checks(mesh, config, num_envs: int = 8) -> dict:
    policy = _policy(config)
    params = jax.jit(policy.init_params)(jax.random.key(3))
    obs = jnp.asarray(np.random.default_rng(1).uniform(0, 512, (num_envs, 2, 20)), jnp.float32)
    ctx = jnp.zeros((num_envs, 0, 2), jnp.float32)  # a teacher: no action context
    mask = jnp.zeros((num_envs, 0), bool)
    key = jax.random.key(4)
    rule = DecisionRule(num_candidates=16, mode_coef=0.5, n_modes=3)
    _, ref = jax.jit(make_decide(policy, params, rule))(obs, ctx, mask, key)
    sharded = shard_decide(make_decide(policy, replicate(params, mesh), rule), mesh, num_envs)
    _, got = sharded(obs, ctx, mask, key)
    cands = got["candidates"]

    def picked(aux) -> np.ndarray:  # which candidate each env executes: the one the window is a copy of
        c, w = np.asarray(aux["candidates"]), np.asarray(aux["window"])
        return np.argmin(np.abs(c - w[:, None]).max(axis=(2, 3)), axis=1)

    idx = picked(got)
    return {
        "chosen_max_diff": _max_diff(ref["window"], got["window"]),
        "z_max_diff": _max_diff(ref["z"], got["z"]),
        "cands_max_diff": _max_diff(ref["candidates"], cands),
        "idx_equal": bool(np.array_equal(picked(ref), idx)),
        "idx": idx.tolist(),
        "cands_shape": list(cands.shape),
        "cands_shard_shape": list(cands.addressable_shards[0].data.shape),
        "cands_spread": float(jnp.std(cands)),
    }


def collect_checks(config) -> dict:
    """Host teacher collection with `collect.mesh.enabled` (4 devices) vs without, and with padded batches."""
    from experiments.configs import pusht_s2l
    from s2l_jax.data.replay_store import load_replay
    from s2l_jax.distill.collect import collect_teacher_rollouts

    policy = _policy(config)
    params = jax.jit(policy.init_params)(jax.random.key(3))
    stores = {}
    with tempfile.TemporaryDirectory() as tmp:
        # a 1-device mesh (one device, as without the CPU's split); 8 envs split 2 per device, by the
        # config or by the CPU's own split (no mesh asked for); 6 envs padded to 8 (two of them repeats,
        # dropped after sampling)
        runs = (("one", True, 1, 8), ("mesh", True, -1, 8), ("cores", False, -1, 8), ("padded", True, -1, 6))
        for name, enabled, devices, num_envs in runs:
            cfg = pusht_s2l.collect_config(0)
            cfg.num_episodes, cfg.num_envs, cfg.max_steps = num_envs, num_envs, 16
            cfg.mesh.enabled, cfg.mesh.data = enabled, devices
            collect_teacher_rollouts(policy, params, cfg, "pusht", Path(tmp) / name)
            replay = load_replay(Path(tmp) / name / "rollouts.zarr")
            stores[name] = {
                "actions": [replay.episode(i)["action"] for i in range(replay.num_episodes)],
                "seeds": replay.meta_values("seed"),
            }
    one, mesh, padded = stores["one"], stores["mesh"], stores["padded"]
    return {
        "seeds": [one["seeds"], mesh["seeds"], padded["seeds"], stores["cores"]["seeds"]],
        "lengths": [len(a) for a in mesh["actions"]],
        "action_max_diff": _max_diff(one["actions"], mesh["actions"]),
        "cores_action_max_diff": _max_diff(one["actions"], stores["cores"]["actions"]),
        "action_spread": float(np.std(np.concatenate(one["actions"]))),
        "padded_lengths": [len(a) for a in padded["actions"]],
        "padded_finite": bool(all(np.isfinite(a).all() for a in padded["actions"])),
    }


def cores_checks(config) -> dict:
    """The CPU's own split (`host_mesh`, no mesh asked for) of a host decision vs a 1-device mesh: which
    batch sizes split over how many devices, and the decisions they give."""
    from s2l_jax.parallel import host_mesh
    from s2l_jax.policies.decision import make_act_fn

    policy = _policy(config)
    params = jax.jit(policy.init_params)(jax.random.key(3))
    rule = DecisionRule(num_candidates=16, mode_coef=0.5, n_modes=3)
    one = make_act_fn(policy, params, rule, mesh=make_mesh(1))
    cores = make_act_fn(policy, params, rule)
    out = {"split": {str(b): (lambda m: m.size if m else 1)(host_mesh(b)) for b in (1, 6, 7, 8, 12)}}
    for b in (6, 7):  # split over 3 devices; not split (7 is prime)
        obs = np.random.default_rng(b).uniform(0, 512, (b, 2, 20)).astype(np.float32)
        ctx, mask = np.zeros((b, 0, 2), np.float32), np.zeros((b, 0), bool)
        (a_one, aux_one), (a_cores, aux_cores) = (f(obs, ctx, mask, jax.random.key(5)) for f in (one, cores))
        out[str(b)] = {
            "action_max_diff": _max_diff(a_one, a_cores),
            "z_max_diff": _max_diff(aux_one["z"], aux_cores["z"]),
            "action_spread": float(np.std(a_one)),
            "shape": list(np.shape(a_cores)),
        }
    return out


def global_rows_checks(mesh) -> dict:
    local = np.arange(12 * 3, dtype=np.float32).reshape(12, 3)
    arr = global_rows({"x": local}, mesh)["x"]
    return {
        "equal": bool(np.array_equal(np.asarray(arr), local)),
        "shard_shapes": sorted({tuple(s.data.shape) for s in arr.addressable_shards}),
        "spec": str(arr.sharding.spec),
    }


def loop_checks(config) -> dict:
    """`train_and_evaluate` with `mesh.enabled` on all 4 devices vs without a mesh, and a bad batch size."""
    from conftest import write_circle_demos

    from s2l_jax.train.checkpoint import load_policy
    from s2l_jax.train.loop import train_and_evaluate

    with tempfile.TemporaryDirectory() as tmp:
        config.data.path = write_circle_demos(Path(tmp) / "demos.zarr")
        config.eval.val_episodes = 0
        runs = {}
        for enabled in (False, True):
            config.mesh.enabled = enabled
            summary = train_and_evaluate(config, Path(tmp) / f"mesh_{enabled}", stop_at=10)
            runs[enabled] = (summary, load_policy(Path(tmp) / f"mesh_{enabled}" / "ckpt", which="latest")[1])
        config.train.batch_size = 30
        try:
            train_and_evaluate(config, Path(tmp) / "bad")
            error = ""
        except ValueError as e:
            error = str(e)
    return {
        "ema_max_diff": _max_diff(runs[False][1], runs[True][1]),
        "num_devices": [runs[False][0]["num_devices"], runs[True][0]["num_devices"]],
        "steps": [runs[False][0]["steps"], runs[True][0]["steps"]],
        "bad_batch_error": error,
    }


def main() -> None:
    mesh = make_mesh(-1)
    config = pusht_teacher.get_config("smoke")
    out = {
        "num_devices": jax.device_count(),
        "mesh_shape": dict(mesh.shape),
        "axis": DATA_AXIS,
        "seconds": {},
    }
    checks = {
        "train": lambda: train_checks(mesh, config),
        "sampling": lambda: sampling_checks(mesh, config),
        "global_rows": lambda: global_rows_checks(mesh),
        "collect": lambda: collect_checks(config),
        "cores": lambda: cores_checks(config),
        "loop": lambda: loop_checks(config),
    }
    for name, check in checks.items():
        t0 = time.perf_counter()
        out[name] = check()
        out["seconds"][name] = round(time.perf_counter() - t0, 2)
    json.dump(out, sys.stdout, default=str)


if __name__ == "__main__":
    main()
