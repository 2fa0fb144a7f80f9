"""Denoiser networks (DP's 1-D U-Net and a residual MLP)."""
