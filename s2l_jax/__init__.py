"""s2l_jax: Short-to-Long Distillation of diffusion policies in JAX/Flax."""
