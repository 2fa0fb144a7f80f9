"""DDPM/DDIM schedules, losses and samplers as pure functions."""
