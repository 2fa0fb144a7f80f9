"""The `eval` command's own config: which env backend runs a saved checkpoint's episodes, and every
option `eval` takes, to override on the command line.

    python -m experiments eval --checkpoint RUN/ckpt --config experiments/configs/eval.py:mjx
    python -m experiments eval --checkpoint RUN/ckpt --config experiments/configs/eval.py \
        --config.eval.num_episodes=20 --config.eval.sampler.method=ddim --config.eval.sampler.num_steps=3

Variants: `pymunk` (default, DP's env) and `mjx` (the MJX twin: all episodes as one jitted scan). The
variant sets `env.backend`; every other field applies only when given on the command line, so the
checkpoint's own eval settings (episodes, noise kind and levels, decision rule) are kept otherwise.
`--config.eval.n_action_steps=1` evaluates a chunk teacher closed loop. The values below only give each
field its type.
"""

import ml_collections

from experiments.configs.common import env_fields, eval_fields

VARIANTS = ("pymunk", "mjx")


def get_config(arg: str = "pymunk") -> ml_collections.ConfigDict:
    if arg not in VARIANTS:
        raise ValueError(f"unknown variant {arg!r}; valid: {VARIANTS}")
    return ml_collections.ConfigDict({"env": env_fields(arg), "eval": eval_fields()})
