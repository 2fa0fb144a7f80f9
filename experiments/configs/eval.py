"""The `eval` command's own config: which env backend runs a saved checkpoint's episodes, and every
option `eval` takes, to override on the command line.

    python -m experiments eval --checkpoint RUN/ckpt --config experiments/configs/eval.py:mjx
    python -m experiments eval --checkpoint RUN/ckpt --config experiments/configs/eval.py \
        --config.eval.num_episodes=20 --config.eval.method=ddim --config.eval.num_steps=3

Variants: `pymunk` (default, DP's env) and `mjx` (the MJX twin: all episodes as one jitted scan). The
variant sets `env.backend`; every other field applies only when given on the command line, so the
checkpoint's own eval settings (episodes, noise kind and levels, decision rule) are kept otherwise. The
defaults below are only there to give each field its type.
"""

import ml_collections

VARIANTS = ("pymunk", "mjx")


def eval_options() -> ml_collections.ConfigDict:
    """Every `eval` field: the checkpoint's own unless overridden (see s2l_jax.eval.run.evaluate_checkpoint)."""
    return ml_collections.ConfigDict(
        {
            "num_episodes": 100,
            "noise_kind": "bid",  # Push-T's; RoboMimic checkpoints record "gaussian"
            "noise_levels": (0.0, 1.0),
            "method": "",  # another sampler than the policy's own ("" = its own), e.g. "ddim" ...
            "num_steps": 0,  # ... with this many steps (0 = its own)
            "n_action_steps": 0,  # actions executed per predicted chunk (0 = the policy's own)
            "init_noise_scale": 0.0,  # the sampler's initial noise scale (0 = the policy's own)
            "which": "best",  # "best" (by validation score) or "latest"
            "seed_start": 0,  # the first seed (0 = the task's test seeds)
            "num_candidates": 0,  # mode seeking: N candidates per decision (0 = one draw) ...
            "mode_coef": 0.5,  # ... picked by kNN density with this d
            "pick": "density",  # ... or "farthest": the one acting farthest from the agent, of those d keeps
            "max_envs": 0,  # host envs at once (0 = all episodes); a robosuite env holds ~120 MB
            "gif_episodes": 0,  # GIFs of the first episodes (Push-T, pymunk backend)
        }
    )


def get_config(arg: str = "pymunk") -> ml_collections.ConfigDict:
    if arg not in VARIANTS:
        raise ValueError(f"unknown variant {arg!r}; valid: {VARIANTS}")
    return ml_collections.ConfigDict({"env": {"backend": arg, "physics": ""}, "eval": eval_options()})
