"""A diffusion policy as pure functions: condition building, training loss and batched chunk sampling.

One class serves both roles of S2L: the chunk teacher (context 0, horizon 16, executes 8) and the context
student (c previous commanded actions, short horizon, executes 1). All arrays inside are normalized units;
`predict` takes and returns env units.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections
from flax import struct

from s2l_jax.data.normalizer import Normalizer
from s2l_jax.diffusion import DiffusionSchedule, diffusion_loss, inference_timesteps, make_schedule, sample
from s2l_jax.models import ConditionalUnet1D, make_denoiser
from s2l_jax.models.unet import film_at, film_tables

CONTEXT_MODES = ("film", "prefix")
TRAIN_TIMESTEPS = ("all", "sampler")


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """Static shape and sampling settings of a policy (hashable, so it can close over jit)."""

    obs_dim: int
    action_dim: int
    n_obs_steps: int = 2
    horizon: int = 16  # length of the predicted (and trained) chunk
    n_action_steps: int = 8  # actions executed per decision
    action_offset: int = 1  # index of the first executed action in the chunk (DP: n_obs_steps - 1)
    context: int = 0  # c previous commanded actions (the student's context; 0 for the teacher)
    context_mode: str = "film"  # "film": context joins the global FiLM condition; "prefix": see below
    context_noise: float = 0.0  # σ of the Gaussian corrupting the context at every training use
    num_train_steps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    sampler: str = "ddpm"
    num_inference_steps: int = 100
    clip_sample: bool = True
    # "trailing" starts few-step DDIM at t = T−1 (pure noise); diffusers' "leading" would start k=3 at
    # t=66 from pure noise, which ruins few-step samples. Both give the same 100-step sequence.
    timestep_spacing: str = "trailing"
    # the sampler's initial noise is this × N(0, I): 1 = as published; < 1 a colder start (less spread
    # between the draws of consecutive decisions). Set by config.diffusion.init_noise_scale;
    # eval.init_noise_scale tries another on a checkpoint.
    init_noise_scale: float = 1.0
    # the noise levels the loss trains on: "all" draws t ~ U{0, …, T−1} (DP's objective); "sampler" draws t
    # uniformly among the timesteps the policy's own sampler visits (e.g. 99, 66, 32 for DDIM-3, trailing),
    # so a few-step student spends its training on the levels it is sampled at
    train_timesteps: str = "all"
    sample_unroll: int = 1  # denoising steps per compiled-loop iteration (speed only, same numbers)
    # U-Net only: compute every block's FiLM once per sample instead of at every denoising step
    # (models.unet.film_tables; same numbers up to float rounding, fewer kernels per step).
    precompute_film: bool = True
    # Obs dims (of the newest obs frame) subtracted from every action of the chunk, e.g. (18, 19) = Push-T's
    # agent position: the denoiser then predicts where to go relative to where the agent is. () = absolute.
    action_origin: tuple[int, ...] = ()

    def __post_init__(self):
        if self.action_origin and (len(self.action_origin) != self.action_dim or self.context):
            raise ValueError(
                f"action_origin {self.action_origin} needs one obs dim per action dim ({self.action_dim}) "
                f"and a policy without action context (context={self.context})"
            )
        if not self.init_noise_scale > 0:
            raise ValueError(f"init_noise_scale must be > 0, got {self.init_noise_scale}")
        if self.train_timesteps not in TRAIN_TIMESTEPS:
            raise ValueError(f"unknown train_timesteps {self.train_timesteps!r}; valid: {TRAIN_TIMESTEPS}")
        if self.context_mode not in CONTEXT_MODES:
            raise ValueError(f"unknown context_mode {self.context_mode!r}; valid: {CONTEXT_MODES}")
        if self.action_offset + self.n_action_steps > self.horizon:
            raise ValueError(
                f"action_offset {self.action_offset} + n_action_steps {self.n_action_steps} exceeds "
                f"horizon {self.horizon}"
            )

    @property
    def cond_dim(self) -> int:
        extra = self.context * (self.action_dim + 1) if self.context_mode == "film" else 0
        return self.n_obs_steps * self.obs_dim + extra

    @property
    def sample_horizon(self) -> int:
        # "prefix" mode denoises [context, chunk] jointly and overwrites the context part with the known
        # (noised) context at every step, like inpainting; the denoiser then sees the context in time.
        return self.horizon + (self.context if self.context_mode == "prefix" else 0)

    @classmethod
    def from_config(cls, config: ml_collections.ConfigDict, obs_dim: int, action_dim: int) -> PolicySpec:
        fields = {f.name for f in dataclasses.fields(cls)} - {"obs_dim", "action_dim"}
        unknown = sorted(set(config.keys()) - fields)
        if unknown:
            raise ValueError(f"unknown policy/diffusion config fields {unknown}; valid: {sorted(fields)}")
        kwargs = dict(config.items())
        if "action_origin" in kwargs:
            kwargs["action_origin"] = tuple(int(i) for i in kwargs["action_origin"])
        return cls(obs_dim=obs_dim, action_dim=action_dim, **kwargs)


@struct.dataclass
class DiffusionPolicy:
    """Normalizers and noise schedule (pytree leaves) plus the static spec and denoiser module."""

    obs_norm: Normalizer
    action_norm: Normalizer
    schedule: DiffusionSchedule
    spec: PolicySpec = struct.field(pytree_node=False)
    model: nn.Module = struct.field(pytree_node=False)

    # ---- conditioning -------------------------------------------------------------------------------
    def _cond(self, obs_n: jax.Array, ctx_n: jax.Array | None, ctx_mask: jax.Array | None) -> jax.Array:
        b = obs_n.shape[0]
        parts = [obs_n.reshape(b, -1)]
        if self.spec.context and self.spec.context_mode == "film":
            # Padded slots are zeroed so training (which pads with the first action) and deployment (which
            # has no action yet) present the same input; the mask tells the net which slots are real.
            ctx_n = jnp.where(ctx_mask[..., None], ctx_n, 0.0)
            parts += [ctx_n.reshape(b, -1), ctx_mask.astype(jnp.float32).reshape(b, -1)]
        return jnp.concatenate(parts, axis=-1)

    def _denoise_fn(
        self,
        params: Any,
        ctx_n: jax.Array | None,
        ctx_mask: jax.Array | None,
        cond: jax.Array | None = None,
    ):
        apply = lambda x, t, c: self.model.apply({"params": params}, x, t, c)
        if cond is not None and self.spec.precompute_film and isinstance(self.model, ConditionalUnet1D):
            tables = film_tables(params, cond, self.spec.num_train_steps)
            apply = lambda x, t, c: self.model.apply({"params": params}, x, t, c, film=film_at(tables, t))
        if not (self.spec.context and self.spec.context_mode == "prefix"):
            return apply
        c = self.spec.context
        # Masked-out (padded) context slots are given as zeros so the net can tell them apart.
        known = jnp.where(ctx_mask[..., None], ctx_n, 0.0)

        def denoise(x, t, cond):
            return apply(x.at[:, :c].set(known), t, cond)

        return denoise

    # ---- training -----------------------------------------------------------------------------------
    def init_params(self, key: jax.Array) -> Any:
        s = self.spec
        x = jnp.zeros((1, s.sample_horizon, s.action_dim))
        return self.model.init(key, x, jnp.zeros((1,), jnp.int32), jnp.zeros((1, s.cond_dim)))["params"]

    def loss(self, params: Any, batch: dict[str, jax.Array], key: jax.Array) -> tuple[jax.Array, dict]:
        """Epsilon loss on a normalized batch {obs (B,To,O), action (B,H,A)[, context, context_mask]}."""
        s = self.spec
        key_ctx, key_diff = jax.random.split(key)
        ctx_n, ctx_mask = batch.get("context"), batch.get("context_mask")
        if s.context:
            # Fresh context corruption every time a sample is used (S2L's on-policy noise injection).
            ctx_n = ctx_n + s.context_noise * jax.random.normal(key_ctx, ctx_n.shape)
        cond = self._cond(batch["obs"], ctx_n, ctx_mask)
        x0 = batch["action"]
        mask = None
        if s.context and s.context_mode == "prefix":
            known = jnp.where(ctx_mask[..., None], ctx_n, 0.0)
            x0 = jnp.concatenate([known, x0], axis=1)
            mask = jnp.concatenate([jnp.zeros_like(known), jnp.ones_like(batch["action"])], axis=1)
            apply = lambda p, x, t, c: self.model.apply({"params": p}, x.at[:, : s.context].set(known), t, c)
        else:
            apply = lambda p, x, t, c: self.model.apply({"params": p}, x, t, c)
        return diffusion_loss(
            apply, params, x0, cond, key_diff, self.schedule, mask_BxHxA=mask, timesteps=self.loss_timesteps()
        )

    def loss_timesteps(self) -> jax.Array | None:
        """The timesteps the loss draws from (`spec.train_timesteps`); None = all T of the schedule."""
        s = self.spec
        if s.train_timesteps == "all":
            return None
        return jnp.asarray(inference_timesteps(s.num_train_steps, s.num_inference_steps, s.timestep_spacing))

    # ---- inference ----------------------------------------------------------------------------------
    def sample_normalized(
        self,
        params: Any,
        obs_n: jax.Array,
        key: jax.Array,
        ctx_n: jax.Array | None = None,
        ctx_mask: jax.Array | None = None,
        num_steps: int | None = None,
        method: str | None = None,
    ) -> jax.Array:
        """(B, H, A) normalized chunks for normalized obs (B, To, O)."""
        s = self.spec
        cond = self._cond(obs_n, ctx_n, ctx_mask)
        shape = (obs_n.shape[0], s.sample_horizon, s.action_dim)
        x = sample(
            self._denoise_fn(params, ctx_n, ctx_mask, cond),
            cond,
            key,
            shape,
            self.schedule,
            method=method or s.sampler,
            num_steps=num_steps or s.num_inference_steps,
            clip=s.clip_sample,
            spacing=s.timestep_spacing,
            unroll=s.sample_unroll,
            init_scale=s.init_noise_scale,
        )
        return x[:, s.sample_horizon - s.horizon :]

    def predict(
        self,
        params: Any,
        obs: jax.Array,
        key: jax.Array,
        context: jax.Array | None = None,
        context_mask: jax.Array | None = None,
        num_candidates: int | None = None,
        num_steps: int | None = None,
        method: str | None = None,
    ) -> jax.Array:
        """Chunks in env units: (B, H, A), or (B, N, H, A) with `num_candidates` = N.

        Candidates are vmapped over N keys in one call; obs (B, To, O) and context (B, c, A) in env units.
        """
        obs_n = self.obs_norm.normalize(obs)
        ctx_n = None if context is None else self.action_norm.normalize(context)
        if self.spec.context and ctx_n is None:
            raise ValueError(f"this policy needs a context of {self.spec.context} actions")
        run = lambda k: self.sample_normalized(params, obs_n, k, ctx_n, context_mask, num_steps, method)
        origin = self.action_origin_of(obs)  # (B, 1, A); zeros for absolute actions
        if num_candidates is None:
            return self.action_norm.unnormalize(run(key)) + origin
        chunks = jax.vmap(run)(jax.random.split(key, num_candidates))  # (N, B, H, A)
        return self.action_norm.unnormalize(jnp.swapaxes(chunks, 0, 1)) + origin[:, None]

    def action_origin_of(self, obs: jax.Array) -> jax.Array:
        """(B, 1, A) env-unit offset added to the denoised chunk (spec.action_origin of the newest frame)."""
        if not self.spec.action_origin:
            return jnp.zeros((obs.shape[0], 1, self.spec.action_dim), obs.dtype)
        return obs[:, -1:, jnp.asarray(self.spec.action_origin)]

    def executed(self, chunk: jax.Array) -> jax.Array:
        """The part of a chunk (..., H, A) that is executed: DP's oa_step_convention slice."""
        s = self.spec
        return chunk[..., s.action_offset : s.action_offset + s.n_action_steps, :]


def make_policy(
    config: ml_collections.ConfigDict, obs_norm: Normalizer, action_norm: Normalizer
) -> DiffusionPolicy:
    """Builds a policy from `config.policy`, `config.diffusion` and `config.model`."""
    spec = PolicySpec.from_config(
        ml_collections.ConfigDict({**config.policy.to_dict(), **config.diffusion.to_dict()}),
        obs_dim=obs_norm.dim,
        action_dim=action_norm.dim,
    )
    schedule = make_schedule(spec.num_train_steps, spec.beta_schedule)
    return DiffusionPolicy(obs_norm, action_norm, schedule, spec, make_denoiser(config.model))
