"""DDPM/DDIM schedules, losses and samplers as pure functions."""

from s2l_jax.diffusion.loss import diffusion_loss, q_sample
from s2l_jax.diffusion.sampling import ddim_sample, ddpm_sample, inference_timesteps, sample
from s2l_jax.diffusion.schedule import DiffusionSchedule, make_schedule

__all__ = [
    "DiffusionSchedule",
    "ddim_sample",
    "ddpm_sample",
    "diffusion_loss",
    "inference_timesteps",
    "make_schedule",
    "q_sample",
    "sample",
]
