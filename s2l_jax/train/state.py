"""Train state as a pytree, DP's optimizer (AdamW + cosine warm-up) and EMA, and the fused train step."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import optax
from flax import struct


@struct.dataclass
class TrainState:
    """Everything that changes during training; the RNG is derived from (seed, step), not stored."""

    step: jax.Array
    params: Any
    ema_params: Any
    opt_state: Any


def make_optimizer(config: ml_collections.ConfigDict, total_steps: int) -> optax.GradientTransformation:
    """AdamW(lr, betas (0.95, 0.999), wd) with linear warm-up then cosine decay to 0, as DP trains."""
    warmup = min(config.warmup_steps, max(total_steps - 1, 0))
    schedule = optax.warmup_cosine_decay_schedule(
        init_value=0.0,
        peak_value=config.lr,
        warmup_steps=warmup,
        decay_steps=max(total_steps, warmup + 1),
        end_value=0.0,
    )
    tx = optax.adamw(
        schedule, b1=config.betas[0], b2=config.betas[1], eps=1e-8, weight_decay=config.weight_decay
    )
    if config.get("grad_clip", 0.0):
        tx = optax.chain(optax.clip_by_global_norm(config.grad_clip), tx)
    return tx


def learning_rate(config: ml_collections.ConfigDict, total_steps: Any, step: Any) -> jax.Array:
    """`make_optimizer`'s learning rate at `step` of a `total_steps` run, in jnp: either may be traced."""
    total, step = jnp.asarray(total_steps, jnp.float32), jnp.asarray(step, jnp.float32)
    warmup = jnp.minimum(config.warmup_steps, jnp.maximum(total - 1.0, 0.0))
    decay = jnp.maximum(total, warmup + 1.0) - warmup
    rising = config.lr * step / jnp.maximum(warmup, 1.0)
    # 0.5 (1 + cos πx) as sin²(π(1 − x) / 2): exact near the end, where the rate nears 0, and 0 after it
    left = 1.0 - jnp.clip((step - warmup) / decay, 0.0, 1.0)
    falling = config.lr * jnp.sin(0.5 * jnp.pi * left) ** 2
    return jnp.where(step < warmup, rising, falling)


def schedule_ratio(
    config: ml_collections.ConfigDict, ref_steps: int, total_steps: Any, step: Any
) -> jax.Array:
    """The learning rate of a `total_steps` run over that of a `ref_steps` one (≥ `total_steps`) at `step`:
    scaling the updates of `make_optimizer(config, ref_steps)` by it trains on `total_steps`' schedule
    (AdamW's update, weight decay included, is linear in the rate); 0 where the reference rate is."""
    ref = learning_rate(config, ref_steps, step)
    return jnp.where(ref > 0, learning_rate(config, total_steps, step) / jnp.where(ref > 0, ref, 1.0), 0.0)


def ema_decay(step: jax.Array, power: float = 0.75, max_decay: float = 0.9999) -> jax.Array:
    """DP's EMA warm-up: decay = 1 − (1 + step)^−power, clamped to [0, max_decay]; step 0 copies."""
    decay = 1.0 - (1.0 + step.astype(jnp.float32)) ** (-power)
    return jnp.clip(decay, 0.0, max_decay)


def init_train_state(params: Any, tx: optax.GradientTransformation) -> TrainState:
    return TrainState(
        step=jnp.array(0, jnp.int32), params=params, ema_params=params, opt_state=tx.init(params)
    )


LossFn = Callable[[Any, dict[str, jax.Array], jax.Array], tuple[jax.Array, dict[str, jax.Array]]]

# (state, base_key, data, update_mask=None, num_rows=None, extra=None, lr_scale=None, num_steps=None)
# -> (state, metrics)
ScanSteps = Callable[..., tuple[TrainState, dict[str, jax.Array]]]


def train_step(
    state: TrainState,
    batch: dict[str, jax.Array],
    key: jax.Array,
    loss_fn: LossFn,
    tx: optax.GradientTransformation,
    ema_power: float = 0.75,
    ema_max: float = 0.9999,
    update_mask: Any = None,
    lr_scale: jax.Array | None = None,
) -> tuple[TrainState, dict[str, jax.Array]]:
    """One update of `state` on `batch` (the loss drawing its noise from `key`), then the EMA.

    `update_mask` (a params-shaped pytree of 0/1, e.g. `warm_start.new_rows_mask`) multiplies every update:
    entries at 0 stay frozen (weight decay included), while the optimizer state keeps its usual structure.
    `lr_scale` (a scalar, traced per model by `multi.make_multi_train_steps`) multiplies every update: with
    `make_optimizer`'s AdamW (schedule and weight decay linear in the peak lr, clipping before) that is
    training at `lr_scale · train.lr`.
    """
    (_, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, batch, key)
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    if lr_scale is not None:
        updates = jax.tree.map(lambda u: u * lr_scale.astype(u.dtype), updates)
    if update_mask is not None:
        updates = jax.tree.map(jnp.multiply, updates, update_mask)
    params = optax.apply_updates(state.params, updates)
    decay = ema_decay(state.step, ema_power, ema_max)
    ema = jax.tree.map(lambda e, p: decay * e + (1.0 - decay) * p, state.ema_params, params)
    metrics = {**metrics, "grad_norm": optax.tree_utils.tree_norm(grads)}
    return TrainState(state.step + 1, params, ema, opt_state), metrics


def make_scan_steps(
    loss_fn: LossFn,
    tx: optax.GradientTransformation,
    batch_size: int,
    steps_per_call: int,
    ema_power: float = 0.75,
    ema_max: float = 0.9999,
    batch_sharding: jax.sharding.Sharding | None = None,
    lr_ratio: Callable[[jax.Array, jax.Array], jax.Array] | None = None,
) -> ScanSteps:
    """The pure, unjitted `(state, base_key, data, update_mask=None, num_rows=None, extra=None,
    lr_scale=None, num_steps=None) -> (state, metrics)`: `steps_per_call` `train_step`s in one scan,
    metrics averaged.

    Each step's key is `fold_in(base_key, step)`, split into the batch draw and the loss's key; the batch
    is drawn uniformly with replacement from the rows of `data` (dict of (M, ...) arrays), or from its
    first `num_rows` only (a traced count: padded per-model data), then `extra` (dict of values the loss
    reads, e.g. a per-model σ) joins it. `make_train_steps` jits this for one model and
    `multi.make_multi_train_steps` vmaps it over K, so both run the same step. With `lr_ratio(num_steps,
    step)` (e.g. a partial `schedule_ratio`) and a traced `num_steps`, each update is also scaled by it:
    models of different lengths share one `tx`.
    """

    def one_step(
        state: TrainState, base_key: jax.Array, data: dict, mask, num_rows, extra, lr_scale, num_steps
    ):
        key_idx, key_loss = jax.random.split(jax.random.fold_in(base_key, state.step))
        rows = next(iter(data.values())).shape[0] if num_rows is None else num_rows
        idx_B = jax.random.randint(key_idx, (batch_size,), 0, rows)
        batch = jax.tree.map(lambda x: x[idx_B], data)
        if batch_sharding is not None:
            batch = jax.lax.with_sharding_constraint(batch, batch_sharding)
        batch = {**batch, **(extra or {})}
        if num_steps is not None:
            ratio = lr_ratio(num_steps, state.step)
            lr_scale = ratio if lr_scale is None else lr_scale * ratio
        return train_step(state, batch, key_loss, loss_fn, tx, ema_power, ema_max, mask, lr_scale)

    def scan_steps(state, base_key, data, update_mask=None, num_rows=None, extra=None, lr_scale=None,
                   num_steps=None):  # fmt: skip
        args = (base_key, data, update_mask, num_rows, extra, lr_scale, num_steps)
        step = lambda s, _: one_step(s, *args)
        state, metrics = jax.lax.scan(step, state, None, length=steps_per_call)
        return state, jax.tree.map(jnp.mean, metrics)

    return scan_steps


def make_train_steps(
    loss_fn: LossFn,
    tx: optax.GradientTransformation,
    data: dict[str, jax.Array],
    batch_size: int,
    steps_per_call: int,
    ema_power: float = 0.75,
    ema_max: float = 0.9999,
    batch_sharding: jax.sharding.Sharding | None = None,
    update_mask: Any = None,
) -> Callable[[TrainState, jax.Array], tuple[TrainState, dict[str, jax.Array]]]:
    """A jitted `(state, base_key) -> (state, metrics)` running `steps_per_call` updates in one scan
    (`make_scan_steps`) on the device-resident `data` (dict of (M, ...) arrays).

    Each step's key is `fold_in(base_key, step)`, so a resumed run reproduces an uninterrupted one exactly.
    `batch_sharding` (e.g. `s2l_jax.parallel.data_sharding(mesh)`, with state and data placed on that mesh)
    splits each batch over devices: data parallelism, with gradients all-reduced by XLA.
    `update_mask`: see `train_step`.
    """
    scan_steps = jax.jit(
        make_scan_steps(loss_fn, tx, batch_size, steps_per_call, ema_power, ema_max, batch_sharding)
    )
    # `data` (and the mask) are arguments rather than closed-over constants: constants are copied into the
    # compiled program, and an array spread over several hosts cannot be one.
    return lambda state, base_key: scan_steps(state, base_key, data, update_mask)
