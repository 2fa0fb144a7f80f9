"""Overrides for `eval` of a saved checkpoint: which env backend runs the episodes.

    python -m experiments eval --checkpoint RUN/ckpt --config experiments/configs/eval.py:mjx
    python -m experiments eval --checkpoint RUN/ckpt --config experiments/configs/eval.py --config.env.backend=mjx

Variants: `pymunk` (default, DP's env) and `mjx` (the MJX twin: all episodes as one jitted scan). The
checkpoint's own eval settings (episodes, noise levels) are kept.
"""

import ml_collections

VARIANTS = ("pymunk", "mjx")


def get_config(arg: str = "pymunk") -> ml_collections.ConfigDict:
    if arg not in VARIANTS:
        raise ValueError(f"unknown variant {arg!r}; valid: {VARIANTS}")
    return ml_collections.ConfigDict({"env": {"backend": arg}})
