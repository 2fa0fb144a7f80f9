"""Decision rules for a finished context student on the 100 validation seeds (static env), kept as the
record of results/cpu_2core_student_decide_s39: backward coherence with the previous decision, and
evaluation-time context noise. Not part of the library unless a rule beats the checkpoint's own (kNN
density pick among 4 DDIM-3 draws, d = -0.5).

    python results/cpu_2core_student_decide_s39/probe.py CKPT OUT.json RULE [CANDIDATES [LOOKAHEAD [SIGMA]]]

The student predicts a window a_{t-1} .. a_{t+14} at every env step and executes a_t. A coherence rule
remembers each env's previous chosen window and, among the candidates that the density rule keeps
(RULE=kept: the m = N - floor(|d|(N-1)) sparsest at the checkpoint's d; RULE=all: every candidate),
executes the one whose next LOOKAHEAD predicted actions (a_t ..) lie closest, in normalized action units
(mean per-step L2), to what the previous window predicted for the same steps. The first decision of an
episode has no previous window and picks by density as the checkpoint does. RULE=density is the
checkpoint's own rule, through the same code (a check against the library's evaluation). RULE=far picks,
among the draws the density rule keeps, the one whose executed action lies farthest from the agent (a
direct rule against hovering; it needs no previous window); RULE=farctx the one farthest from the previous
commanded action. MODE_COEF=d (env) replaces the checkpoint's d, which sets the kept draws.

SIGMA > 0 adds Gaussian noise of that standard deviation (normalized action units, as the training's
context noise) to the context of every candidate, a fresh draw per candidate and decision, so the student
sees at evaluation the corrupted context it was trained on.
"""

import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

from s2l_jax.distill.mode_seeking import knn_density, selection_probs
from s2l_jax.envs.noise import NoiseConfig
from s2l_jax.eval.run import evaluate_policy
from s2l_jax.train.checkpoint import restore_policy, write_json_atomic

AGENT_DIMS = (18, 19)  # Push-T's agent position in the obs (TaskSpec.agent_obs_dims)


def candidates_fn(policy, params, num_candidates: int, sigma: float):
    """(params-bound) obs, ctx, mask, key -> (B, N, H, A) env-unit candidates; with sigma > 0 each
    candidate's context is corrupted by its own N(0, sigma²) draw in normalized units."""
    if sigma == 0:
        return lambda obs, ctx, mask, key: policy.predict(
            params, obs, key, ctx, mask, num_candidates=num_candidates
        )
    if policy.spec.action_origin:
        raise ValueError("context noise here assumes absolute actions (no action_origin)")

    def cands(obs, ctx, mask, key):
        obs_n, ctx_n = policy.obs_norm.normalize(obs), policy.action_norm.normalize(ctx)

        def one(k):
            k_noise, k_sample = jax.random.split(k)
            noisy = ctx_n + sigma * jax.random.normal(k_noise, ctx_n.shape)
            return policy.sample_normalized(params, obs_n, k_sample, noisy, mask)

        chunks = jax.vmap(one)(jax.random.split(key, num_candidates))  # (N, B, H, A)
        return policy.action_norm.unnormalize(jnp.swapaxes(chunks, 0, 1))

    return cands


def coherent_act_fn(
    policy, params, rule: str, num_candidates: int, mode_coef: float, lookahead: int, sigma: float = 0.0
):
    """A host act_fn (obs, ctx, mask, key) -> (B, 1, A) that carries each env's previous chosen window."""
    if rule not in ("density", "kept", "all", "far", "farctx"):
        raise ValueError(f"RULE must be density, kept, all, far or farctx, got {rule!r}")
    off = policy.spec.action_offset
    horizon = policy.spec.horizon
    if not 1 <= lookahead <= horizon - off - 1:
        raise ValueError(f"LOOKAHEAD must be in 1..{horizon - off - 1}, got {lookahead}")

    propose = candidates_fn(policy, params, num_candidates, sigma)

    @jax.jit
    def decide(obs, ctx, mask, key, prev, has_prev):
        k_sample, k_pick = jax.random.split(key)
        cands = propose(obs, ctx, mask, k_sample)  # (B, N, H, A)
        cn = policy.action_norm.normalize(cands)
        pn = policy.action_norm.normalize(prev)
        z = jax.vmap(lambda c: knn_density(c, 3))(cn)  # (B, N)
        probs = jax.vmap(lambda zz: selection_probs(zz, mode_coef))(z)
        keys = jax.random.split(k_pick, cands.shape[0])
        by_density = jax.vmap(lambda k, p: jax.random.categorical(k, jnp.log(p)))(keys, probs)
        # candidate step off+l (a_{t+l}) against the previous window's step off+l+1 (the same time)
        fut = cn[:, :, off : off + lookahead]
        was = pn[:, None, off + 1 : off + 1 + lookahead]
        dist = jnp.mean(jnp.sqrt(jnp.sum((fut - was) ** 2, axis=-1) + 1e-12), axis=-1)  # (B, N)
        if rule == "kept":
            dist = jnp.where(probs > 0, dist, jnp.inf)
        by_coherence = jnp.argmin(dist, axis=-1)
        # far: of the draws the density rule keeps, the one whose executed action lies farthest from the
        # agent (env units), whatever the previous plan
        # (farctx: from the previous commanded action instead, the context's newest; at an episode's
        # first decision, which has none, from the agent)
        agent = obs[:, -1, jnp.asarray(AGENT_DIMS)]  # (B, A)
        if rule == "farctx":
            agent = jnp.where(has_prev[:, None], ctx[:, -1], agent)
        move = jnp.linalg.norm(cands[:, :, off] - agent[:, None], axis=-1)  # (B, N)
        by_motion = jnp.argmax(jnp.where(probs > 0, move, -jnp.inf), axis=-1)
        if rule in ("far", "farctx"):
            idx = by_motion
        else:
            idx = by_density if rule == "density" else jnp.where(has_prev, by_coherence, by_density)
        chosen = jnp.take_along_axis(cands, idx[:, None, None, None], axis=1)[:, 0]
        return chosen

    state = {}

    def act(obs, ctx, mask, key):
        b = obs.shape[0]
        prev = state.get("prev")
        has_prev = mask[:, -1] if mask.shape[1] else np.zeros(b, bool)
        if prev is None or prev.shape[0] != b:
            prev = np.zeros((b, horizon, policy.spec.action_dim), np.float32)
        chosen = np.asarray(decide(obs, ctx, mask, key, prev, jnp.asarray(has_prev)))
        state["prev"] = chosen
        return np.asarray(policy.executed(jnp.asarray(chosen)))

    return act


def main(argv: list[str]) -> None:
    ckpt, out, rule = argv[1], argv[2], argv[3]
    candidates = int(argv[4]) if len(argv) > 4 else 4
    lookahead = int(argv[5]) if len(argv) > 5 else 8
    sigma = float(argv[6]) if len(argv) > 6 else 0.0
    policy, params, config, _ = restore_policy(ckpt, "best")
    d = float(os.environ.get("MODE_COEF", config.eval.mode_coef))
    act = coherent_act_fn(policy, params, rule, candidates, d, lookahead, sigma)
    res = evaluate_policy(policy, params, "pusht", 100, NoiseConfig(), seed=0, seed_start=200000, act_fn=act)
    keys = ("mean_score", "mean_score_ci95", "success_rate", "still_fraction", "scores", "seeds", "noise")
    row = {"checkpoint": ckpt, "rule": rule, "candidates": candidates, "lookahead": lookahead, "mode_coef": d}
    row["context_noise"] = sigma
    row.update({k: res[k] for k in keys if k in res})
    write_json_atomic(out, row)
    print(json.dumps({k: v for k, v in row.items() if k != "scores"}))


if __name__ == "__main__":
    main(sys.argv)
