"""Training loop, train state and checkpoints."""
