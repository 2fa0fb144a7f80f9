"""Pieces every config shares: DP's denoisers, the evaluation fields, and declared deviations from the paper."""

from typing import Any

import ml_collections

from s2l_jax.io.records import value_text
from s2l_jax.pipeline.sweep_fields import field_parent

# SPEC §1 / the paper's Tables 1-2: what a variant departs from must be declared with `deviate`
DEVIATION_KINDS = ("scale", "method")


def unet(down_dims: tuple[int, ...] = (256, 512, 1024), step_embed_dim: int = 256, dtype: str = "float32",
         resample_impl: str = "xla") -> ml_collections.ConfigDict:  # fmt: skip
    """DP's ConditionalUnet1D (kernel 5, 8 groups); `resample_impl` is how its stride-2 convs run ("xla"
    or "matmul": the same params and sums, see models.unet.Downsample1d)."""
    return ml_collections.ConfigDict(
        {
            "kind": "unet",
            "down_dims": down_dims,
            "kernel_size": 5,
            "n_groups": 8,
            "diffusion_step_embed_dim": step_embed_dim,
            "dtype": dtype,
            "resample_impl": resample_impl,
        }
    )


def mlp(width: int = 512, num_blocks: int = 4) -> ml_collections.ConfigDict:
    """The residual-MLP denoiser with a condition encoder, for CPU runs (SPEC §3)."""
    return ml_collections.ConfigDict(
        {"kind": "mlp", "width": width, "num_blocks": num_blocks, "step_embed_dim": 128, "encode_cond": True,
         "dtype": "float32"}
    )  # fmt: skip


def decision_rule(
    num_candidates: int = 1, mode_coef: float = 0.5, pick: str = "density"
) -> ml_collections.ConfigDict:
    """`policies.decision.DecisionRule`: one draw (1), or N candidates picked by mode seeking with d."""
    return ml_collections.ConfigDict(
        {"num_candidates": num_candidates, "mode_coef": mode_coef, "pick": pick, "n_modes": 3}
    )


def sampler(method: str = "", num_steps: int = 0) -> ml_collections.ConfigDict:
    """`policies.decision.Sampler`: "" and 0 are the policy's own sampler and step count."""
    return ml_collections.ConfigDict({"method": method, "num_steps": num_steps})


def env_fields(backend: str = "pymunk") -> ml_collections.ConfigDict:
    """Where episodes run: `backend` "pymunk" (the host envs: pymunk Push-T, robosuite) or "mjx" (the MJX
    twin, Push-T), the twin's PhysicsParams overrides `physics`, and `workers` > 0 host-env processes that
    step the episodes in parallel, with the same results (0 = the task's way: Push-T in this process,
    robosuite one process per core)."""
    return ml_collections.ConfigDict({"backend": backend, "physics": "", "workers": 0})


def eval_fields(
    noise_kind: str = "bid", noise_levels: tuple[float, ...] = (0.0, 1.0)
) -> ml_collections.ConfigDict:
    """How a policy is evaluated and validated: what a checkpoint carries, and what `eval` overrides."""
    return ml_collections.ConfigDict(
        {
            "num_episodes": 100,
            "noise_kind": noise_kind,
            "noise_levels": noise_levels,
            "seed_start": 0,  # the first test seed (0 = the task's own; 200000.. are the validation seeds)
            "max_envs": 0,  # host envs at once (0 = all episodes); a robosuite env holds ~120 MB
            "max_steps": 0,  # steps per episode at most (0 = the task's limit); shorter: quick checks only
            "rule": decision_rule(),
            "sampler": sampler(),
            "val_episodes": 20,  # closed-loop validation episodes that pick the best checkpoint (0 = none)
            "val_seed_start": 200_000,
            # eval command only
            "which": "best",  # "best" (by validation score) or "latest"
            "n_action_steps": 0,  # actions executed per chunk (0 = the policy's own; 1 = closed loop)
            "init_noise_scale": 0.0,  # the sampler's initial noise scale (0 = the policy's own)
            "gif_episodes": 0,  # GIFs of the first episodes (Push-T, pymunk backend)
        }
    )


def deviate(c: ml_collections.ConfigDict, field: str, value: Any, kind: str, reason: str) -> None:
    """Sets `field` (dotted, from the config's root) to `value` and records the departure in
    `c.deviations`, which the report carries as {field, paper, here, kind, reason}."""
    if kind not in DEVIATION_KINDS:
        raise ValueError(f"deviation kind {kind!r}; valid: {DEVIATION_KINDS}")
    node, leaf = field_parent(c, field)
    paper = node[leaf]
    with node.unlocked():
        node[leaf] = value
    entry = {
        "field": field,
        "paper": value_text(paper),
        "here": value_text(value),
        "kind": kind,
        "reason": reason,
    }
    earlier = [d for d in c.get("deviations", ()) if d["field"] == field]
    if earlier:  # a variant built on another: the paper's value is the first one's
        entry["paper"] = earlier[0]["paper"]
    c.deviations = (*(d for d in c.get("deviations", ()) if d["field"] != field), entry)
