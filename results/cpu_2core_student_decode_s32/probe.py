"""Decoding probes of a finished context student on the 100 validation seeds (static env), kept as the
record of results/cpu_2core_student_decode_s32: temporal ensembling of its predicted futures, other
samplers, and hand-picked DDIM timesteps. Not part of the library (none of them beat its DDIM-3 rule).

    python results/cpu_2core_student_decode_s32/probe.py CKPT ENSEMBLE [CANDIDATES [STEPS [METHOD]]]

ENSEMBLE: "off", or the weight exponent m of a temporal ensemble: the action executed at step t averages
every earlier prediction of a_t, the one made at step s weighted exp(m·(t−s)) (m=0: equal weights,
m<0: newer ones weigh more). CANDIDATES, STEPS, METHOD: the decision rule (default: the checkpoint's
4 draws at d=-0.5, the policy's own sampler). TS=99,66,32,8 (env) replaces the DDIM timesteps.
"""

import json
import os
import sys

import jax
import numpy as np

import s2l_jax.diffusion.sampling as sampling
from s2l_jax.envs.noise import NoiseConfig
from s2l_jax.eval.rollout import make_act_fn, mode_seeking_decision_fn
from s2l_jax.eval.run import evaluate_policy
from s2l_jax.train.checkpoint import restore_policy


def ensembled(chunk_fn, offset: int, m: float):
    """A host act_fn that executes the weighted mean of every prediction of the current step so far."""
    state = {}

    def act(obs, ctx, mask, key):
        future = np.asarray(chunk_fn(obs, ctx, mask, key))[:, offset:, :]  # (B, F, A): a_t, a_t+1, ...
        b, f, a = future.shape
        acc, w = state.get("acc", np.zeros((b, f, a))), state.get("w", np.zeros((b, f)))
        weights = np.exp(m * np.arange(f))[None, :]  # a prediction j steps ahead is j steps old at use
        acc, w = acc + weights[..., None] * future, w + weights
        out = acc[:, 0] / w[:, :1]
        state["acc"] = np.concatenate([acc[:, 1:], np.zeros((b, 1, a))], axis=1)
        state["w"] = np.concatenate([w[:, 1:], np.zeros((b, 1))], axis=1)
        return out[:, None].astype(np.float32)

    return act


def main(argv: list[str]) -> None:
    ckpt, ensemble = argv[1], argv[2]
    candidates = int(argv[3]) if len(argv) > 3 else 4
    steps = int(argv[4]) if len(argv) > 4 else None
    method = argv[5] if len(argv) > 5 else None
    if os.environ.get("TS"):
        ts = np.array([int(x) for x in os.environ["TS"].split(",")], np.int32)
        sampling.inference_timesteps = lambda *_args, **_kw: ts
        steps = len(ts)
    policy, params, config, _ = restore_policy(ckpt, "best")
    rule = {"num_steps": steps, "method": method, "num_candidates": candidates}
    rule["mode_coef"] = float(config.eval.mode_coef)
    if ensemble == "off":  # the library's decision function: the pick's executed action
        act = make_act_fn(policy, params, **rule)
    else:
        decide = mode_seeking_decision_fn(policy, params, **rule, with_aux=True)
        chunk_fn = jax.jit(lambda o, c, k, key: decide(o, c, k, key)[1]["chunk"])
        act = ensembled(chunk_fn, policy.spec.action_offset, float(ensemble))
    res = evaluate_policy(policy, params, "pusht", 100, NoiseConfig(), seed=0, seed_start=200000, act_fn=act)
    keys = ("mean_score", "mean_score_ci95", "success_rate", "still_fraction")
    print(json.dumps({"ensemble": ensemble, "steps": steps, "method": method, **{k: res[k] for k in keys}}))


if __name__ == "__main__":
    main(sys.argv)
