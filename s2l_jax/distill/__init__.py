"""Short-to-Long Distillation: mode seeking and teacher collection."""
