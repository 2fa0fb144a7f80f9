"""How a trained policy's test score (chunk teacher or student) depends on inference settings alone.

    python benchmarks/teacher_inference.py --checkpoint runs/pusht_s2l_cpu_v4/teacher/ckpt \\
        --settings "nact=8;nact=4;nact=15;nact=8,fixed_noise=1;nact=8,candidates=16" --out F.json

Each setting is a comma-separated set of:
  nact=K         execute K actions of each predicted chunk (the policy's own: its n_action_steps)
  method=M, steps=S   another sampler (ddpm | ddim) / number of denoising steps
  fixed_noise=1  the same sampling key at every decision of an episode (each env keeps its own noise):
                 a deterministic policy of the observation, to see whether fresh noise helps or hurts
  candidates=N   N candidate chunks per decision and the mode-seeking pick (kNN density, d=0.5); runs
                 on the MJX twin, where the selection lives (the others run on pymunk)
  d=X            the mode coefficient of that pick (default 0.5)
  mjx=1          on the MJX twin without candidates: the baseline of a candidates=N setting
  masked_context=1  (a context student) its context masked out at every decision, as at an episode's
                 start: how much the student's score rests on its previous actions
All settings use the same seeds (the 100 test seeds, or --seed-start's) and evaluation key; the JSON holds
score, CI, success, wall time.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

import s2l_jax.eval.run as run
from s2l_jax.envs.noise import NoiseConfig
from s2l_jax.eval.run import EvalSetup
from s2l_jax.io import write_json_atomic
from s2l_jax.pipeline.checkpoint_eval import with_policy_fields
from s2l_jax.policies.decision import DecisionRule, Sampler, make_act_fn
from s2l_jax.train.checkpoint import load_policy

KEYS = {
    "nact": int,
    "method": str,
    "steps": int,
    "fixed_noise": int,
    "candidates": int,
    "masked_context": int,
    "d": float,
    "mjx": int,
}


def parse_setting(text: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in filter(None, text.split(",")):
        key, sep, value = item.partition("=")
        if not sep or key not in KEYS:
            raise ValueError(f"bad setting {item!r}: expected key=value with key in {sorted(KEYS)}")
        out[key] = KEYS[key](value)
    if out.get("masked_context") and (out.get("fixed_noise") or _on_mjx(out)):
        raise ValueError(
            f"bad setting {text!r}: masked_context combines with neither fixed_noise nor candidates/mjx"
        )
    if out.get("fixed_noise") and _on_mjx(out):
        raise ValueError(f"bad setting {text!r}: fixed_noise runs on pymunk, not with candidates/mjx")
    if "d" in out and out.get("candidates", 0) <= 1:
        raise ValueError(f"bad setting {text!r}: d is the mode coefficient of a candidates=N (N > 1) pick")
    return out


def _on_mjx(setting: dict[str, Any]) -> bool:
    return setting.get("candidates", 0) > 1 or bool(setting.get("mjx"))


def fixed_key_act_fn(policy, params, key: jax.Array, sampler: Sampler = Sampler()):
    """The policy's decision function with every decision sampled from `key` (the rollout's keys ignored)."""
    act = make_act_fn(policy, params, sampler=sampler)
    return lambda obs, ctx, mask, _key: act(obs, ctx, mask, key)


def masked_context_act_fn(policy, params, sampler: Sampler = Sampler()):
    """The policy's decision function with its context mask all zeros: no previous action is seen."""
    if not policy.spec.context:
        raise ValueError("masked_context=1 needs a policy with an action context (a student)")
    act = make_act_fn(policy, params, sampler=sampler)
    return lambda obs, ctx, mask, key: act(obs, ctx, np.zeros_like(mask), key)


def evaluate_setting(
    restored: tuple, setting: dict[str, Any], episodes: int, seed_start: int = 0
) -> dict[str, Any]:
    """`restored` = load_policy's (policy, params, config), loaded once for all settings; `seed_start`
    0 = the task's test seeds."""
    policy, params, config = restored
    policy = with_policy_fields(policy, config, n_action_steps=setting.get("nact", 0))
    sampler = Sampler(method=setting.get("method", ""), num_steps=setting.get("steps", 0))
    backend = "mjx" if _on_mjx(setting) else "pymunk"
    setup = EvalSetup(config.task, episodes, seed_start=seed_start, backend=backend)
    t0 = time.perf_counter()
    if _on_mjx(setting):  # the MJX twin, where one candidate is one draw
        rule = DecisionRule(
            num_candidates=max(1, setting.get("candidates", 1)), mode_coef=setting.get("d", 0.5)
        )
        res = run.evaluate_policy(policy, params, setup, NoiseConfig(), rule, sampler)
    else:
        act_fn = None  # the policy's own decisions
        if setting.get("masked_context"):
            act_fn = masked_context_act_fn(policy, params, sampler)
        elif setting.get("fixed_noise"):
            act_fn = fixed_key_act_fn(policy, params, jax.random.key(123), sampler)
        res = run.evaluate_policy(policy, params, setup, NoiseConfig(), sampler=sampler, act_fn=act_fn)
    keep = ("mean_score", "mean_score_ci95", "success_rate", "success_rate_ci95", "mean_length", "scores")
    return {
        **{k: res[k] for k in keep},
        "backend": backend,
        "n_action_steps": policy.spec.n_action_steps,
        "wall_s": time.perf_counter() - t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--settings", required=True, help="';'-separated settings (see above)")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed-start", type=int, default=0, help="first seed (0 = the test seeds; 200000 = val)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    settings = [s.strip() for s in args.settings.split(";") if s.strip()]
    parsed = [parse_setting(s) for s in settings]  # every setting is checked before the first runs
    restored = load_policy(args.checkpoint)
    out: dict[str, Any] = {
        "checkpoint": args.checkpoint,
        "device": str(jax.devices()[0]),
        "seed_start": args.seed_start,
        "settings": {},
    }
    for text, setting in zip(settings, parsed, strict=True):
        out["settings"][text] = evaluate_setting(restored, setting, args.episodes, args.seed_start)
        write_json_atomic(Path(args.out), out)  # after each: a run cut short keeps its numbers
        r = out["settings"][text]
        print(f"{text:32s} {r['mean_score']:.3f} ± {r['mean_score_ci95']:.3f}  success {r['success_rate']:.2f}"
              f"  ({r['backend']}, {r['wall_s']:.0f} s)", flush=True)  # fmt: skip
    print(json.dumps({k: round(v["mean_score"], 3) for k, v in out["settings"].items()}))


if __name__ == "__main__":
    main()
