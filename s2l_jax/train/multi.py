"""K policies of one shape trained as one vmapped train state: per-model keys, data, values and learning rate."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from s2l_jax.train.state import LossFn, TrainState, init_train_state, make_scan_steps

if TYPE_CHECKING:
    from s2l_jax.policies.diffusion_policy import DiffusionPolicy

# (state_K, keys_K[, active_K]) -> (state_K, metrics_K): every leaf gains a leading model axis K
MultiTrainSteps = Callable[..., tuple[TrainState, dict[str, jax.Array]]]


def stack_states(states: Sequence[TrainState]) -> TrainState:
    """K train states of one structure -> one whose every leaf has a leading axis K."""
    return jax.tree.map(lambda *x_K: jnp.stack(x_K), *states)


@jax.jit
def _take(tree_K: Any, index: jax.Array) -> Any:
    return jax.tree.map(lambda x_K: x_K[index], tree_K)


def model_slice(tree_K: Any, k: int) -> Any:
    """Model k's part of a stacked pytree (a TrainState, params or metrics), as one compiled program for
    every k (slicing leaf by leaf dispatches one op a leaf: ~600 for a DP U-Net's train state)."""
    return _take(tree_K, jnp.asarray(k, jnp.int32))


def models_subset(tree_K: Any, ks: Sequence[int]) -> Any:
    """Models `ks`' parts of a stacked pytree, stacked in that order, as one compiled program."""
    return _take(tree_K, jnp.asarray(ks, jnp.int32))


def unstack_state(state_K: TrainState) -> list[TrainState]:
    """The inverse of `stack_states`."""
    return [model_slice(state_K, k) for k in range(int(state_K.step.shape[0]))]


def init_states(
    init_params: Callable[[jax.Array], Any], tx: optax.GradientTransformation, keys_K: jax.Array
) -> TrainState:
    """`init_train_state(init_params(key), tx)` for each of the K keys, as one stacked state."""
    return jax.jit(jax.vmap(lambda key: init_train_state(init_params(key), tx)))(keys_K)


def with_context_noise(policy: DiffusionPolicy) -> LossFn:
    """`policy.loss` with the context-noise σ read from `batch["context_noise"]` (a traced scalar), so K
    models of different σ share one compiled step (σ goes in through `per_model`).

    The wrapper draws the corruption itself, from the same key and with the same draw as `policy.loss`
    (`key_ctx, _ = split(key)`; context + σ·N(0, I)), then calls the loss of a copy of the policy with
    σ = 0 on the corrupted context; there `ctx + 0·noise` leaves it unchanged and the diffusion noise comes
    from the same `key_diff`. So each batch's loss equals `policy.loss` with `spec.context_noise = σ`
    sample for sample, not only in distribution (tests/test_multi_model.py checks it).
    """
    if not policy.spec.context:
        raise ValueError("with_context_noise needs a policy with action context (spec.context > 0)")
    clean = policy.replace(spec=dataclasses.replace(policy.spec, context_noise=0.0))

    def loss(params: Any, batch: dict[str, jax.Array], key: jax.Array) -> tuple[jax.Array, dict]:
        batch = dict(batch)
        sigma = batch.pop("context_noise")
        ctx_BxCxA = batch["context"]
        key_ctx, _ = jax.random.split(key)
        batch["context"] = ctx_BxCxA + sigma * jax.random.normal(key_ctx, ctx_BxCxA.shape)
        return clean.loss(params, batch, key)

    return loss


def make_multi_train_steps(
    loss_fn: LossFn,
    tx: optax.GradientTransformation,
    data: dict[str, jax.Array],
    batch_size: int,
    steps_per_call: int,
    shared_data: bool = False,
    num_rows_K: jax.Array | None = None,
    per_model: dict[str, jax.Array] | None = None,
    lr_scale_K: jax.Array | None = None,
    ema_power: float = 0.75,
    ema_max: float = 0.9999,
    update_mask: Any = None,
    num_steps_K: Sequence[int] | None = None,
    lr_ratio: Callable[[jax.Array, jax.Array], jax.Array] | None = None,
) -> MultiTrainSteps:
    """A jitted `(state_K, keys_K[, active_K]) -> (state_K, metrics_K)`: `state.make_scan_steps` (the step
    `make_train_steps` runs) vmapped over K models, one compiled program; model k ends where
    `make_train_steps` takes it alone (tests/test_multi_model.py).

    `data`: dict of (K, M, ...) arrays, model k's rows at [k]; or (M, ...) arrays all models sample from
    (`shared_data=True`, one copy in memory). `num_rows_K` (K,) ints: model k samples its first n_k rows
    only, so datasets of different window counts train together padded to one M. `per_model`: dict of
    (K, ...) values merged into every batch of model k (e.g. `{"context_noise": σ_K}` with
    `with_context_noise`). `lr_scale_K` (K,) multiplies each model's updates (`state.train_step`).
    `num_steps_K` (K,) with `lr_ratio` (a partial `state.schedule_ratio` of the run `tx` was made for, the
    longest): model k follows the schedule of a `num_steps_K[k]`-step run (`state.make_scan_steps`).
    `update_mask` is shared by all models. `active_K` (K,) bools, if given, keeps the state of the models
    at False as it was (finished or stopped models ride along, frozen); pass it on every call or on none,
    or it compiles twice. Metrics are each model's means over the call's steps, shape (K,).
    """
    rows = next(iter(data.values())).shape[0 if shared_data else 1]
    if num_rows_K is not None:
        n_K = np.asarray(num_rows_K)
        if n_K.min() < 1 or n_K.max() > rows:
            raise ValueError(f"num_rows_K must lie in [1, {rows}] (the rows of data), got {n_K.tolist()}")
        num_rows_K = jnp.asarray(n_K, jnp.int32)
    per_model = dict(per_model or {})
    lr_scale_K = None if lr_scale_K is None else jnp.asarray(lr_scale_K, jnp.float32)
    if (num_steps_K is None) != (lr_ratio is None):
        raise ValueError("num_steps_K and lr_ratio go together: pass both or neither")
    num_steps_K = None if num_steps_K is None else jnp.asarray(num_steps_K, jnp.int32)
    scan_steps = make_scan_steps(
        loss_fn, tx, batch_size, steps_per_call, ema_power, ema_max, lr_ratio=lr_ratio
    )
    # (state, base_key, data, update_mask, num_rows, extra, lr_scale, num_steps): the mask is shared
    in_axes = (0, 0, None if shared_data else 0, None, 0, 0, 0, 0)

    @jax.jit
    def scan_models(state_K, keys_K, data, mask, num_rows_K, extra_K, lr_scale_K, num_steps_K, active_K):
        args = (state_K, keys_K, data, mask, num_rows_K, extra_K, lr_scale_K, num_steps_K)
        if keys_K.shape[0] == 1:  # one model: the plain step, bit for bit (vmap picks other kernels)
            one = [a if axis is None else jax.tree.map(lambda x: x[0], a) for a, axis in zip(args, in_axes)]
            new_K, metrics_K = jax.tree.map(lambda x: x[None], scan_steps(*one))
        else:
            new_K, metrics_K = jax.vmap(scan_steps, in_axes=in_axes)(*args)
        if active_K is not None:
            keep = lambda new, old: jnp.where(active_K.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)
            new_K = jax.tree.map(keep, new_K, state_K)
        return new_K, metrics_K

    # data and the per-model values are arguments, not closed-over constants (see make_train_steps)
    def train_steps(state_K: TrainState, keys_K: jax.Array, active_K: jax.Array | None = None):
        return scan_models(
            state_K, keys_K, data, update_mask, num_rows_K, per_model, lr_scale_K, num_steps_K, active_K
        )

    return train_steps
