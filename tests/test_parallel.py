"""Data parallelism on a device mesh: sharded train step and sampling vs one device, multi-host helpers."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.configs import pusht_teacher
from s2l_jax.data.normalizer import min_max
from s2l_jax.parallel import (
    check_divisible,
    cluster_kind,
    data_sharding,
    initialize_from_env,
    largest_divisor,
    make_mesh,
    mesh_from_config,
    place_for_training,
    place_training_set,
    process_rows,
)
from s2l_jax.policies.diffusion_policy import make_policy
from s2l_jax.train.state import init_train_state, make_optimizer, make_train_steps

CHECKS = Path(__file__).with_name("sharded_checks.py")
MULTIPROCESS = Path(__file__).with_name("multiprocess_checks.py")


@pytest.fixture(scope="module")
def four_devices() -> dict:
    """Runs tests/sharded_checks.py in a fresh process with 4 fake CPU devices (this one already has 1)."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
    proc = subprocess.run(
        [sys.executable, str(CHECKS)], capture_output=True, text=True, env=env, timeout=300, check=False
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout)
    assert out["num_devices"] == 4 and out["mesh_shape"] == {"data": 4}
    return out


@pytest.mark.slow
def test_sharded_train_step_matches_one_device(four_devices):
    r = four_devices["train"]["sharded"]  # rows split over devices; the loop test covers replicated data
    assert r["step"] == 10
    assert r["param_change"] > 1e-5  # the 10 updates moved the params far more than the tolerance below
    assert r["params_max_diff"] < 1e-6 and r["ema_max_diff"] < 1e-6
    np.testing.assert_allclose(*r["loss"], rtol=1e-6)
    np.testing.assert_allclose(*r["grad_norm"], rtol=1e-5)
    assert r["params_replicated"] and r["hlo_has_all_reduce"]  # replicated params, gradients all-reduced
    assert r["data_shard_rows"] == [16]


@pytest.mark.slow  # the 4-device checks share one ~50 s subprocess; test_one_device_mesh stays in CI
def test_sharded_sampling_and_selection_match_unsharded(four_devices):
    r = four_devices["sampling"]
    assert r["cands_shape"] == [8, 16, 16, 2] and r["cands_shard_shape"] == [2, 16, 16, 2]
    assert r["idx_equal"] and len(set(r["idx"])) > 1
    assert r["cands_spread"] > 50.0  # pixels: candidates differ, so equality below is not trivial
    assert r["cands_max_diff"] < 1e-2 and r["chosen_max_diff"] < 1e-2  # pixels, on a 512-px range
    assert r["z_max_diff"] < 1e-6


@pytest.mark.slow
def test_collection_on_four_device_mesh_matches_one_device(four_devices):
    r = four_devices["collect"]
    assert r["seeds"][0] == r["seeds"][1] == list(range(10_000, 10_008))
    assert r["lengths"] == [16] * 8  # max_steps=16, no stall rule: every episode runs its 16 steps
    assert (
        r["action_spread"] > 50.0
    )  # pixels: the untrained teacher's actions differ, so equality is not trivial
    assert r["action_max_diff"] < 1e-2  # pixels, on a 512-px range
    assert r["seeds"][3] == r["seeds"][0] and r["cores_action_max_diff"] < 1e-2  # the CPU's own split
    assert r["seeds"][2] == list(range(10_000, 10_006)) and r["padded_lengths"] == [16] * 6
    assert r["padded_finite"]


@pytest.mark.slow
def test_cpu_cores_split_host_decisions_evenly(four_devices):
    r = four_devices["cores"]
    assert r["split"] == {"1": 1, "6": 3, "7": 1, "8": 4, "12": 4}  # the largest even split, <= 4 devices
    assert r["6"]["shape"] == [6, 8, 2] and r["7"]["shape"] == [7, 8, 2]
    assert r["6"]["action_spread"] > 50.0  # pixels: the untrained teacher's actions differ
    assert r["6"]["action_max_diff"] < 1e-2 and r["6"]["z_max_diff"] < 1e-5  # split: float rounding only
    assert r["7"]["action_max_diff"] == 0.0 and r["7"]["z_max_diff"] == 0.0  # not split: the same program


@pytest.mark.slow
def test_global_rows_from_process_local_data(four_devices):
    r = four_devices["global_rows"]
    assert r["equal"] and r["shard_shapes"] == [[3, 3]] and r["spec"] == "P('data',)"


@pytest.mark.slow
def test_train_loop_on_four_device_mesh(four_devices):
    r = four_devices["loop"]
    assert r["num_devices"] == [1, 4] and r["steps"] == [10, 10]  # mesh off, then on (replicated data)
    assert r["ema_max_diff"] < 1e-6
    assert "train.batch_size=30 is not divisible by the 4 devices" in r["bad_batch_error"]
    assert "28 or 32" in r["bad_batch_error"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_two_processes(args: list[str], env: dict[str, str], timeout: int, cwd=None) -> list[tuple[str, str]]:
    """Runs `args` as a 2-process JAX job on this machine (a fresh coordinator port, process ids 0 and 1,
    `env` on top of this one's); asserts both exit 0 and returns their (stdout, stderr)."""
    job = {
        **os.environ,
        **env,
        "JAX_COORDINATOR_ADDRESS": f"127.0.0.1:{_free_port()}",
        "JAX_NUM_PROCESSES": "2",
    }
    procs = [
        subprocess.Popen(
            args,
            env={**job, "JAX_PROCESS_ID": str(i)},
            cwd=cwd,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    outs = [p.communicate(timeout=timeout) for p in procs]
    assert all(p.returncode == 0 for p in procs), [err[-2000:] for _, err in outs]
    return outs


@pytest.mark.slow
def test_two_processes_train_like_one_device():
    """A 2-process job on CPU (2 devices each, gloo collectives): each process feeds half the rows."""
    outs = _run_two_processes([sys.executable, str(MULTIPROCESS)], {}, timeout=300)
    # gloo logs its connections on stdout too; the JSON is process 0's last line
    r = json.loads([line for line in outs[0][0].splitlines() if line.startswith("{")][-1])
    assert (
        r["initialized"] and r["process_count"] == 2 and r["global_devices"] == 4 and r["local_devices"] == 2
    )
    assert r["data_rows_global"] == 64 and r["data_rows_local"] == 32
    assert r["param_change"] > 1e-5 and r["params_max_diff"] < 1e-6
    np.testing.assert_allclose(*r["loss"], rtol=1e-6)


@pytest.mark.slow
def test_two_process_train_command_writes_its_files_once(tmp_path, circle_demos):
    """`python -m experiments train` started twice as one 2-process job: process 0 alone writes the recipe,
    metrics log and summary (they used to race: duplicated log lines, a vanished .tmp file)."""
    root = Path(__file__).resolve().parents[1]
    env = {
        "JAX_PLATFORMS": "cpu",
        "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
        "PYTHONPATH": str(root),
    }
    args = [
        sys.executable,
        "-m",
        "experiments",
        "train",
        "--config",
        str(root / "experiments/configs/pusht_teacher.py:smoke"),
        f"--config.data.path={circle_demos}",
        "--config.mesh.enabled=True",
        "--config.eval.val_episodes=0",
        f"--out={tmp_path / 'run'}",
    ]
    _run_two_processes(args, env, cwd=root, timeout=400)
    c = pusht_teacher.get_config("smoke")
    steps = [
        json.loads(line)["step"] for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    ]
    k = c.train.steps_per_call
    assert steps == list(range(k, c.train.num_steps + 1, k))  # one record per call, not one per process
    summary = json.loads((tmp_path / "run" / "train_summary.json").read_text())
    assert summary["num_devices"] == 4 and summary["finished"]
    assert (tmp_path / "run" / "ckpt" / "policy.json").exists()
    assert not list((tmp_path / "run").rglob("*.tmp"))


def test_one_device_mesh_is_bit_identical():
    """One device is the degenerate mesh: the sharded train step gives exactly today's numbers."""
    c = pusht_teacher.get_config("smoke")
    policy = make_policy(
        c, min_max(np.stack([np.zeros(20), np.ones(20)])), min_max(np.stack([np.zeros(2), np.ones(2)]))
    )
    rng = np.random.default_rng(0)
    data_np = {
        "obs": rng.uniform(-1, 1, (40, 2, 20)).astype(np.float32),
        "action": rng.uniform(-1, 1, (40, 16, 2)).astype(np.float32),
    }
    tx = make_optimizer(c.train, c.train.num_steps)
    state0 = init_train_state(jax.jit(policy.init_params)(jax.random.key(0)), tx)
    mesh = make_mesh(1)
    plain = make_train_steps(policy.loss, tx, jax.tree.map(jnp.asarray, data_np), 8, 3)
    state_m, data_m = place_for_training(state0, data_np, mesh, 8)
    meshed = make_train_steps(policy.loss, tx, data_m, 8, 3, batch_sharding=data_sharding(mesh))
    key = jax.random.key(1)
    (s_plain, m_plain), (s_mesh, m_mesh) = plain(state0, key), meshed(state_m, key)
    assert float(m_plain["loss"]) == float(m_mesh["loss"]) and int(s_mesh.step) == 3
    for a, b in zip(jax.tree.leaves(s_plain), jax.tree.leaves(s_mesh), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_mesh_from_config_and_device_counts():
    c = pusht_teacher.get_config("smoke")
    assert mesh_from_config(c) is None  # disabled by default
    c.mesh.enabled = True
    assert dict(mesh_from_config(c).shape) == {"data": jax.device_count()}
    with pytest.raises(ValueError, match="asks for 2 devices but 1 are available"):
        make_mesh(2, jax.devices()[:1])


def test_check_divisible_message():
    check_divisible(256, 4, "train.batch_size")
    with pytest.raises(ValueError, match=r"batch_size=10 is not divisible by the 4 devices.*e\.g\. 8 or 12"):
        check_divisible(10, 4, "train.batch_size")


def test_process_rows_hand_computed():
    assert [process_rows(10, i, 3) for i in range(3)] == [slice(0, 3), slice(3, 6), slice(6, 9)]
    # two local devices per process: 10 // 3 = 3 rows rounded down to 2
    assert [process_rows(10, i, 3, multiple_of=2) for i in range(3)] == [
        slice(0, 2),
        slice(2, 4),
        slice(4, 6),
    ]
    assert process_rows(7, 0, 1) == slice(0, 7)
    with pytest.raises(ValueError, match="cannot give each of 4 processes"):
        process_rows(3, 0, 4)
    with pytest.raises(ValueError, match="outside"):
        process_rows(10, 3, 3)


def test_single_process_dataset_layouts():
    mesh = make_mesh(1)
    data = {"obs": np.arange(15, dtype=np.float32).reshape(5, 3)}
    for layout in ("auto", "replicated", "sharded"):
        placed = place_training_set(data, mesh, layout)
        np.testing.assert_array_equal(np.asarray(placed["obs"]), data["obs"])
    with pytest.raises(ValueError, match=r"unknown mesh\.dataset"):
        place_training_set(data, mesh, "striped")


SLURM = {"SLURM_JOB_ID": "7", "SLURM_STEP_NODELIST": "n[1-2]", "SLURM_PROCID": "1", "SLURM_LOCALID": "0"}


def test_cluster_kind_from_environment():
    explicit = {"JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "1"}
    assert cluster_kind(explicit) == "explicit"
    assert cluster_kind({**explicit, "JAX_NUM_PROCESSES": "1"}) is None
    assert cluster_kind({**SLURM, "SLURM_NTASKS": "4"}) == "slurm"
    assert cluster_kind({**SLURM, "SLURM_NTASKS": "1"}) is None  # `srun -n 1` runs as a plain process
    ompi = {"OMPI_MCA_orte_hnp_uri": "1@tcp://10.0.0.1:5", "OMPI_COMM_WORLD_RANK": "0"}
    assert cluster_kind({**ompi, "OMPI_COMM_WORLD_SIZE": "2"}) == "ompi"
    assert cluster_kind({"HOME": "/root"}) is None


def test_initialize_from_env_passes_the_coordinates(monkeypatch):
    calls = []
    monkeypatch.setattr(jax.distributed, "initialize", lambda **kw: calls.append(kw))
    assert not initialize_from_env({})
    assert calls == []
    env = {"JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "1"}
    assert initialize_from_env(env)
    assert calls == [{"coordinator_address": "10.0.0.1:1234", "num_processes": 2, "process_id": 1}]
    assert initialize_from_env({**SLURM, "SLURM_NTASKS": "2"})
    assert calls[-1] == {"cluster_detection_method": "slurm"}


def test_largest_even_split():
    assert [largest_divisor(b, 4) for b in (1, 2, 3, 6, 7, 8, 12, 50)] == [1, 2, 3, 3, 1, 4, 4, 2]
    assert largest_divisor(100, 16) == 10 and largest_divisor(256, 16) == 16 and largest_divisor(0, 4) == 1


_CORES_PROBE = """
import json, sys
import jax
from s2l_jax.parallel import host_mesh, use_cpu_cores
if sys.argv[1] == "late":
    jax.numpy.ones(1)  # JAX has started: its device count is fixed
n = use_cpu_cores()
print(json.dumps({"set": n, "devices": jax.local_device_count(), "mesh_6": getattr(host_mesh(6), "size", 1)}))
"""


@pytest.mark.parametrize("case", ["default", "user", "late"])
def test_cpu_devices_one_per_core_unless_set(case):
    """The entrypoint's `use_cpu_cores`: one CPU device per usable core, unless the user set a count or
    JAX has already started."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_NUM_CPU_DEVICES"}
    env["JAX_PLATFORMS"] = "cpu"
    env["XLA_FLAGS"] = env.get("XLA_FLAGS", "").replace("--xla_force_host_platform_device_count", "--x")
    if case == "user":
        env["JAX_NUM_CPU_DEVICES"] = "1"
    proc = subprocess.run(
        [sys.executable, "-c", _CORES_PROBE, case], capture_output=True, text=True, env=env, timeout=120
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.loads(proc.stdout)
    cores = len(os.sched_getaffinity(0))
    if case == "default":
        assert r["set"] == cores and r["devices"] == cores
        assert r["mesh_6"] == max(d for d in range(1, min(cores, 6) + 1) if 6 % d == 0)
    else:
        assert r["set"] is None and r["devices"] == 1 and r["mesh_6"] == 1
