"""Ancestral DDPM and DDIM samplers (diffusers' step numerics) as one jit/vmap-able lax.scan each."""

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from s2l_jax.diffusion.schedule import MIN_VARIANCE, DiffusionSchedule

DenoiseFn = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]
SPACINGS = ("leading", "trailing")
METHODS = ("ddpm", "ddim")


def inference_timesteps(num_train_steps: int, num_steps: int, spacing: str = "leading") -> np.ndarray:
    """The descending timesteps visited by a k-step sampler.

    "leading" (diffusers' default, what DP's schedulers use): step_ratio = T // k and
    timesteps = arange(k)·step_ratio reversed, e.g. T=100, k=3 → [66, 33, 0] and k=1 → [0]. Leading
    spacing never starts at t = T−1 when k ∤ T (k=8 starts at 84), and k=1 visits only t = 0, so it
    treats pure noise as an almost clean sample; few-step quality is poor with it for that reason. "trailing" counts down from T−1
    instead: round(arange(T, 0, −T/k)) − 1, e.g. k=3 → [99, 66, 32], k=1 → [99].
    """
    if not 1 <= num_steps <= num_train_steps:
        raise ValueError(f"num_steps must be in [1, {num_train_steps}], got {num_steps}")
    if spacing == "leading":
        step_ratio = num_train_steps // num_steps
        ts = (np.arange(num_steps) * step_ratio)[::-1]
    elif spacing == "trailing":
        ts = np.round(np.arange(num_train_steps, 0, -num_train_steps / num_steps)).astype(np.int64) - 1
    else:
        raise ValueError(f"unknown spacing {spacing!r}; valid: {', '.join(SPACINGS)}")
    return ts.astype(np.int32)


def _step_alpha_bars(schedule: DiffusionSchedule, ts: np.ndarray) -> tuple[jax.Array, jax.Array, jax.Array]:
    """ᾱ_t and ᾱ_prev for each visited t, where prev is the next visited timestep (ᾱ = 1 after the last).

    For leading spacing prev = t − T//k, exactly diffusers' `previous_timestep`; set_alpha_to_one=True
    (DP's setting) makes the final ᾱ_prev = 1. For trailing spacing diffusers would still use
    t − T//k, which can land one step off the visited sequence; we use the visited sequence.
    """
    prev = np.concatenate([ts[1:], [-1]]).astype(np.int32)
    ab = schedule.alphas_cumprod
    ab_t = ab[jnp.asarray(ts)]
    ab_prev = jnp.where(jnp.asarray(prev) >= 0, ab[jnp.asarray(np.maximum(prev, 0))], 1.0)
    return jnp.asarray(ts), ab_t, ab_prev


def _predict_x0(x: jax.Array, eps: jax.Array, ab_t: jax.Array, clip: bool) -> jax.Array:
    x0 = (x - jnp.sqrt(1.0 - ab_t) * eps) / jnp.sqrt(ab_t)
    return jnp.clip(x0, -1.0, 1.0) if clip else x0


def _draw_noise(
    key: jax.Array, shape: Sequence[int], num_steps: int, init_scale: float = 1.0
) -> tuple[jax.Array, jax.Array]:
    """All of a sample's Gaussian noise in one draw: normal(key, (k+1, *shape)); [0] (× init_scale) is x_T,
    [i+1] step i.

    One draw instead of one per step because each threefry call costs ~1 s of XLA compile on CPU, and
    one large draw is also the cheaper kernel on GPU.
    """
    z = jax.random.normal(key, (num_steps + 1, *shape), jnp.float32)
    return init_scale * z[0], z[1:]


def _denoise_loop(denoise_fn, cond, key, shape, ts, ab_t, coefs, update, clip, unroll, init_scale):
    """The denoising scan both samplers share: per step ε̂ = denoise_fn(x, t), x̂_0 from it (clipped), then
    x = update(x, x̂_0, ε̂, *that step's coefs, z) with z the step's drawn noise."""
    x_init, step_noise = _draw_noise(key, shape, len(ts), init_scale)
    batch = shape[0]

    def step(x, inputs):
        t, a_t, *c, z = inputs
        eps = denoise_fn(x, jnp.full((batch,), t, jnp.int32), cond).astype(jnp.float32)
        return update(x, _predict_x0(x, eps, a_t, clip), eps, *c, z), None

    x, _ = jax.lax.scan(step, x_init, (ts, ab_t, *coefs, step_noise), unroll=unroll)
    return x


def ddpm_sample(
    denoise_fn: DenoiseFn,
    cond: jax.Array,
    key: jax.Array,
    shape: Sequence[int],
    schedule: DiffusionSchedule,
    clip: bool = True,
    num_steps: int | None = None,
    spacing: str = "leading",
    unroll: int = 1,
    init_scale: float = 1.0,
) -> jax.Array:
    """Ancestral DDPM sampling, step for step diffusers' DDPMScheduler (epsilon, fixed_small, clip).

    Each step: ε̂ = denoise_fn(x_t, t_B, cond); x̂_0 = (x_t − sqrt(1−ᾱ_t)ε̂)/sqrt(ᾱ_t), clipped to
    [−1, 1]; x_prev = posterior mean(x̂_0, x_t) + sqrt(max(β̃_t, 1e-20))·z, with no noise at t = 0.
    β_t is formed as 1 − ᾱ_t/ᾱ_prev, so num_steps < T (strided DDPM) matches diffusers too.

    Args:
      denoise_fn: ``(x_BxHxA, t_B int32, cond) -> eps_BxHxA``, e.g. a closure over model params.
      cond: passed through to denoise_fn unchanged.
      key: all noise is ``normal(key, (k+1, *shape))``: [0] is the initial x, [i+1] step i's z.
      shape: (B, H, A), static.
      num_steps: static; None means all T steps.
      unroll: denoising steps per iteration of the compiled loop (``lax.scan``'s unroll; static).
      init_scale: the initial x is ``init_scale`` × the drawn noise (1 = the sampler as published; < 1
        draws from a colder start, fewer far-off samples, less spread between draws).
    """
    num_steps = schedule.num_train_steps if num_steps is None else num_steps
    ts, ab_t, ab_prev = _step_alpha_bars(
        schedule, inference_timesteps(schedule.num_train_steps, num_steps, spacing)
    )
    beta_prod_t = 1.0 - ab_t
    current_alpha = ab_t / ab_prev
    current_beta = 1.0 - current_alpha
    coef_x0 = jnp.sqrt(ab_prev) * current_beta / beta_prod_t
    coef_xt = jnp.sqrt(current_alpha) * (1.0 - ab_prev) / beta_prod_t
    std = jnp.sqrt(jnp.maximum((1.0 - ab_prev) / beta_prod_t * current_beta, MIN_VARIANCE))
    std = jnp.where(ts > 0, std, 0.0)

    def update(x, x0, eps, c0, ct, s, z):
        return c0 * x0 + ct * x + s * z

    coefs = (coef_x0, coef_xt, std)
    return _denoise_loop(denoise_fn, cond, key, shape, ts, ab_t, coefs, update, clip, unroll, init_scale)


def ddim_sample(
    denoise_fn: DenoiseFn,
    cond: jax.Array,
    key: jax.Array,
    shape: Sequence[int],
    schedule: DiffusionSchedule,
    num_steps: int,
    eta: float | jax.Array = 0.0,
    clip: bool = True,
    spacing: str = "leading",
    unroll: int = 1,
    init_scale: float = 1.0,
) -> jax.Array:
    """DDIM sampling over a k-step sub-sequence (see ``inference_timesteps``), as diffusers' DDIMScheduler.

    Each step: x̂_0 as in DDPM (clipped); σ_t = η·sqrt((1−ᾱ_prev)/(1−ᾱ_t)·(1 − ᾱ_t/ᾱ_prev));
    x_prev = sqrt(ᾱ_prev)·x̂_0 + sqrt(1 − ᾱ_prev − σ_t²)·ε̂ + σ_t·z. The direction term uses the model's
    ε̂, not one re-derived from the clipped x̂_0 (diffusers' use_clipped_model_output=False).
    η = 0 is deterministic given the initial noise; η may be a traced scalar. Arguments and the key's
    use (``normal(key, (k+1, *shape))``, ``init_scale``) are as in ``ddpm_sample``; num_steps is static.
    """
    ts, ab_t, ab_prev = _step_alpha_bars(
        schedule, inference_timesteps(schedule.num_train_steps, num_steps, spacing)
    )
    variance = (1.0 - ab_prev) / (1.0 - ab_t) * (1.0 - ab_t / ab_prev)
    sigma = eta * jnp.sqrt(variance)
    # Rounding can push 1 − ᾱ_prev − σ² a hair below 0 when ᾱ_prev = 1; clamp before the sqrt.
    dir_coef = jnp.sqrt(jnp.maximum(1.0 - ab_prev - sigma**2, 0.0))

    def update(x, x0, eps, a_prev, d, s, z):
        return jnp.sqrt(a_prev) * x0 + d * eps + s * z

    coefs = (ab_prev, dir_coef, sigma)
    return _denoise_loop(denoise_fn, cond, key, shape, ts, ab_t, coefs, update, clip, unroll, init_scale)


def sample(
    denoise_fn: DenoiseFn,
    cond: jax.Array,
    key: jax.Array,
    shape: Sequence[int],
    schedule: DiffusionSchedule,
    method: str = "ddpm",
    num_steps: int | None = None,
    eta: float | jax.Array = 0.0,
    clip: bool = True,
    spacing: str = "leading",
    unroll: int = 1,
    init_scale: float = 1.0,
) -> jax.Array:
    """Dispatches to ``ddpm_sample`` or ``ddim_sample``; num_steps=None means all T steps."""
    if method == "ddpm":
        return ddpm_sample(
            denoise_fn,
            cond,
            key,
            shape,
            schedule,
            clip=clip,
            num_steps=num_steps,
            spacing=spacing,
            unroll=unroll,
            init_scale=init_scale,
        )
    if method == "ddim":
        num_steps = schedule.num_train_steps if num_steps is None else num_steps
        return ddim_sample(
            denoise_fn,
            cond,
            key,
            shape,
            schedule,
            num_steps,
            eta=eta,
            clip=clip,
            spacing=spacing,
            unroll=unroll,
            init_scale=init_scale,
        )
    raise ValueError(f"unknown sampling method {method!r}; valid: {', '.join(METHODS)}")
