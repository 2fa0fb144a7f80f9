"""K vmapped models train as K separate `make_train_steps` runs (one model: bit for bit): per-model keys,
data, σ and lr."""

import functools

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
import pytest

from s2l_jax.data.training_set import build_training_set, fit_normalizers
from s2l_jax.envs.toy import expert_demos
from s2l_jax.policies.diffusion_policy import make_policy
from s2l_jax.train.multi import (
    init_states,
    make_multi_train_steps,
    model_slice,
    stack_states,
    unstack_state,
    with_context_noise,
)
from s2l_jax.train.state import (
    TrainState,
    init_train_state,
    learning_rate,
    make_optimizer,
    make_train_steps,
    schedule_ratio,
)

K, BATCH, STEPS_PER_CALL, CALLS = 3, 32, 10, 2
NUM_STEPS = STEPS_PER_CALL * CALLS


def _config(context_noise: float = 0.1, lr: float = 3e-3) -> ml_collections.ConfigDict:
    return ml_collections.ConfigDict(
        {
            "policy": {"n_obs_steps": 1, "horizon": 1, "n_action_steps": 1, "action_offset": 0, "context": 2,
                       "context_noise": context_noise},
            "diffusion": {"num_train_steps": 10, "num_inference_steps": 10},
            "model": {"kind": "mlp", "width": 32, "num_blocks": 1, "step_embed_dim": 16},
            "train": {"lr": lr, "betas": (0.95, 0.999), "weight_decay": 1e-6, "warmup_steps": 5},
        }
    )  # fmt: skip


def _policy_and_data(config):
    obs, actions, ends = expert_demos(range(30))
    obs_norm, action_norm = fit_normalizers(obs, actions)
    policy = make_policy(config, obs_norm, action_norm)
    data = build_training_set(obs, actions, ends, policy.spec, obs_norm, action_norm)
    return policy, {k: np.asarray(v) for k, v in data.items()}


def _pad(v: np.ndarray, rows: int) -> np.ndarray:
    """`v` padded to `rows` rows with NaN (a sampled padded row would turn every parameter NaN)."""
    fill = np.nan if v.dtype.kind == "f" else 0
    return np.concatenate([v, np.full((rows - len(v), *v.shape[1:]), fill, v.dtype)])


def _assert_states_close(a: TrainState, b: TrainState, atol: float = 1e-6) -> None:
    assert int(a.step) == int(b.step)
    for x, y in zip(jax.tree.leaves((a.params, a.ema_params)), jax.tree.leaves((b.params, b.ema_params))):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=atol)


def _run(train_steps, state, *args):
    metrics = None
    for _ in range(CALLS):
        state, metrics = train_steps(state, *args)
    return state, metrics


def _random_start(policy, tx, seed: int) -> TrainState:
    """A train state of random params, drawn in NumPy: jitting the policy's init would cost a compile."""
    rng = np.random.default_rng(seed)
    shapes = jax.eval_shape(policy.init_params, jax.random.key(0))
    params = jax.tree.map(lambda s: jnp.asarray(0.3 * rng.standard_normal(s.shape), s.dtype), shapes)
    return init_train_state(params, tx)


def test_k_vmapped_models_equal_k_separate_runs_with_their_keys_data_context_noise_and_lr():
    """Models 0 and 2 differ in init, key and data only (one single-model program serves both); model 1
    also samples 7 fewer windows of NaN-padded data and has its own σ (through `with_context_noise`)
    and learning rate. Each must end where `make_train_steps` takes it alone."""
    config = _config(context_noise=0.1)
    policy, full = _policy_and_data(config)
    rows = len(full["obs"])
    sizes, sigmas, lr_scales = (rows, rows - 7, rows), (0.1, 0.5, 0.1), (1.0, 2.0, 1.0)
    rng = np.random.default_rng(0)
    subsets = [{n: v[rng.permutation(rows)[:size]] for n, v in full.items()} for size in sizes]
    data_K = {n: jnp.asarray(np.stack([_pad(s[n], rows) for s in subsets])) for n in full}
    tx = make_optimizer(config.train, NUM_STEPS)
    starts = [_random_start(policy, tx, seed) for seed in range(K)]
    train_keys_K = jax.random.split(jax.random.key(1), K)
    multi = make_multi_train_steps(
        with_context_noise(policy), tx, data_K, BATCH, STEPS_PER_CALL, num_rows_K=sizes,
        per_model={"context_noise": jnp.asarray(sigmas, jnp.float32)}, lr_scale_K=lr_scales,
    )  # fmt: skip
    state_K, metrics_K = _run(multi, stack_states(starts), train_keys_K)
    assert metrics_K["loss"].shape == (K,)

    for k, state_k in enumerate(unstack_state(state_K)):
        config_k = _config(context_noise=sigmas[k], lr=config.train.lr * lr_scales[k])
        policy_k = make_policy(config_k, policy.obs_norm, policy.action_norm)
        tx_k = make_optimizer(config_k.train, NUM_STEPS)
        data_k = jax.tree.map(jnp.asarray, subsets[k])
        single = make_train_steps(policy_k.loss, tx_k, data_k, BATCH, STEPS_PER_CALL)
        state, metrics = _run(single, starts[k], train_keys_K[k])
        _assert_states_close(state_k, state)
        np.testing.assert_allclose(float(metrics_K["loss"][k]), float(metrics["loss"]), rtol=1e-5)


def test_one_vmapped_model_is_the_plain_step_bit_for_bit():
    """K=1 runs `make_train_steps`' own step: the same numbers to the last bit, through the σ wrapper and
    per-model data too (K > 1 differs by float rounding only: vmapped kernels)."""
    config = _config(context_noise=0.3)
    policy, full = _policy_and_data(config)
    data = jax.tree.map(jnp.asarray, full)
    tx = make_optimizer(config.train, NUM_STEPS)
    start, key = _random_start(policy, tx, 0), jax.random.key(1)
    state, metrics = _run(make_train_steps(policy.loss, tx, data, BATCH, STEPS_PER_CALL), start, key)
    sigma_K = {"context_noise": jnp.asarray([0.3], jnp.float32)}
    data_K = jax.tree.map(lambda x: x[None], data)
    multi = make_multi_train_steps(
        with_context_noise(policy), tx, data_K, BATCH, STEPS_PER_CALL, per_model=sigma_K
    )
    state_K, metrics_K = _run(multi, stack_states([start]), key[None], jnp.array([True]))
    _assert_states_close(model_slice(state_K, 0), state, atol=0)
    assert float(metrics_K["loss"][0]) == float(metrics["loss"])
    assert float(metrics_K["grad_norm"][0]) == float(metrics["grad_norm"])


def test_with_context_noise_needs_a_context_policy():
    config = _config()
    config.policy.context = 0
    policy, _ = _policy_and_data(config)
    with pytest.raises(ValueError, match="action context"):
        with_context_noise(policy)


def _toy_loss(params, batch, key):
    loss = jnp.mean((params["w"] - batch["x"]) ** 2)
    return loss, {"loss": loss}


def test_shared_data_plain_loss_and_frozen_inactive_models():
    tx = optax.sgd(0.1)
    init_params = lambda key: {"w": jax.random.normal(key, (2,))}
    init_keys_K = jax.random.split(jax.random.key(3), K)
    states = unstack_state(init_states(init_params, tx, init_keys_K))
    _assert_states_close(states[1], init_train_state(init_params(init_keys_K[1]), tx), atol=0)
    data = {"x": jax.random.normal(jax.random.key(2), (8, 2))}
    multi = make_multi_train_steps(_toy_loss, tx, data, 4, 2, shared_data=True)
    keys_K = jax.random.split(jax.random.key(0), K)
    state_K, _ = multi(stack_states(states), keys_K, jnp.array([True, False, True]))
    np.testing.assert_array_equal(np.asarray(state_K.step), [2, 0, 2])
    _assert_states_close(model_slice(state_K, 1), states[1], atol=0)
    for k in (0, 2):
        _assert_states_close(
            model_slice(state_K, k), make_train_steps(_toy_loss, tx, data, 4, 2)(states[k], keys_K[k])[0]
        )


@pytest.mark.parametrize("total", [1, 3, 5, 6, 20, 301])
def test_learning_rate_is_make_optimizers_schedule(total):
    train = _config().train
    warmup = min(train.warmup_steps, max(total - 1, 0))
    schedule = optax.warmup_cosine_decay_schedule(0.0, train.lr, warmup, max(total, warmup + 1), 0.0)
    steps = np.arange(total + 3)
    got = np.asarray(jax.vmap(lambda s: learning_rate(train, total, s))(jnp.asarray(steps)))
    np.testing.assert_allclose(got, [float(schedule(s)) for s in steps], rtol=1e-5, atol=1e-7 * train.lr)
    assert got[total - 1] > 0 and np.all(got[total:] == 0)  # the last step still learns, none after


def test_models_of_different_lengths_follow_their_own_schedules():
    """Runs of 20 and 30 steps in one vmapped step with the 30-step run's `tx`: through `schedule_ratio`
    each ends where `make_train_steps` takes it alone on its own `make_optimizer` schedule (the 20-step
    run frozen for the last call)."""
    config = _config()
    policy, full = _policy_and_data(config)
    data = jax.tree.map(jnp.asarray, full)
    lengths = (2 * STEPS_PER_CALL, 3 * STEPS_PER_CALL)
    tx = make_optimizer(config.train, max(lengths))
    starts = [_random_start(policy, tx, seed) for seed in range(len(lengths))]
    keys_K = jax.random.split(jax.random.key(4), len(lengths))
    ratio = functools.partial(schedule_ratio, config.train, max(lengths))
    multi = make_multi_train_steps(
        policy.loss, tx, data, BATCH, STEPS_PER_CALL, shared_data=True, num_steps_K=lengths,
        lr_ratio=ratio,
    )  # fmt: skip
    state_K = stack_states(starts)
    for call in range(3):
        state_K, _ = multi(state_K, keys_K, jnp.asarray([call < 2, True]))
    for k, length in enumerate(lengths):
        single = make_train_steps(
            policy.loss, make_optimizer(config.train, length), data, BATCH, STEPS_PER_CALL
        )
        state = starts[k]
        for _ in range(length // STEPS_PER_CALL):
            state, _ = single(state, keys_K[k])
        _assert_states_close(model_slice(state_K, k), state)
    # on the longer run's schedule alone, the shorter run would have gone elsewhere
    longer = make_train_steps(policy.loss, tx, data, BATCH, STEPS_PER_CALL)
    state = starts[0]
    for _ in range(2):
        state, _ = longer(state, keys_K[0])
    gap = max(
        float(jnp.max(jnp.abs(a - b)))
        for a, b in zip(jax.tree.leaves(state.params), jax.tree.leaves(model_slice(state_K, 0).params))
    )
    assert gap > 1e-4


def test_lengths_need_their_ratio():
    with pytest.raises(ValueError, match="num_steps_K and lr_ratio go together"):
        make_multi_train_steps(_toy_loss, optax.sgd(0.1), {"x": jnp.zeros((4, 2))}, 2, 1,
                               shared_data=True, num_steps_K=(1, 2))  # fmt: skip
