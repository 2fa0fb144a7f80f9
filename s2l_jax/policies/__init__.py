"""Diffusion policies: chunk teacher and context student."""
