"""Learnability proxy for the Push-T expert: behaviour-clone its demos with a deterministic MLP, then evaluate.

    PYTHONPATH=. python benchmarks/expert_learnability.py --n_demos 200 --steps 6000 --out learnability.json

Demos from seeds 0..N−1; test seeds 100000.. (disjoint). Input: 2 stacked 20-D observations, min-max
normalised to [−1, 1]; output: a 16-step action chunk (normalised) starting at the first obs step; the
policy executes chunk[1:9] (DP's convention for 2 obs steps, 8 executed actions). `--model diffusion`
trains a residual-MLP DDPM (100 steps, squaredcos_cap_v2, ε-prediction) instead, closer to the teacher.
Measured (2 shared CPU cores, 4000 steps, 200 demos): deterministic MLP 0.24–0.33 test score, DDPM 0.28.
"""

from __future__ import annotations

import argparse
import json
import pickle
import time
from collections.abc import Sequence
from multiprocessing import Pool

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from s2l_jax.envs.batched import BatchedEnv
from s2l_jax.envs.pusht import PushTEnv
from s2l_jax.experts.pusht_expert import run_expert_episode

N_OBS, HORIZON, N_ACT = 2, 16, 8


def _episode(args: tuple[int, int | None]) -> dict:
    seed, style = args
    return run_expert_episode(seed, style=style)


def collect(seeds: Sequence[int], style: int | None, workers: int) -> list[dict]:
    """Expert episodes for `seeds` (the seed's own style unless `style` is given)."""
    jobs = [(int(s), style) for s in seeds]
    if workers <= 1:
        return [_episode(j) for j in jobs]
    with Pool(workers) as pool:
        return pool.map(_episode, jobs)


def windows(episodes: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(obs (M, 2·20), chunk (M, 16, 2)) for every step, padded by repeating the episode's edges as DP does."""
    xs, ys = [], []
    for ep in episodes:
        obs, act = ep["obs"], ep["action"]
        length = len(act)
        for t in range(length):
            o_idx = np.clip(np.arange(t - N_OBS + 1, t + 1), 0, length - 1)
            a_idx = np.clip(np.arange(t - N_OBS + 1, t - N_OBS + 1 + HORIZON), 0, length - 1)
            xs.append(obs[o_idx].reshape(-1))
            ys.append(act[a_idx])
    return np.stack(xs), np.stack(ys)


class MinMax:
    """Per-dimension min-max normalisation to [−1, 1]."""

    def __init__(self, x: np.ndarray):
        flat = x.reshape(-1, x.shape[-1])
        self.lo, self.hi = flat.min(0), flat.max(0)
        self.scale = 2.0 / np.maximum(self.hi - self.lo, 1e-6)

    def fwd(self, x: np.ndarray) -> np.ndarray:
        return (x - self.lo) * self.scale - 1.0

    def inv(self, y: np.ndarray) -> np.ndarray:
        return (y + 1.0) / self.scale + self.lo


class MLP(nn.Module):
    """A residual MLP mapping the stacked observation to a flattened action chunk."""

    width: int = 512
    depth: int = 4

    @nn.compact
    def __call__(self, x_BxO: jax.Array) -> jax.Array:
        h = nn.Dense(self.width)(x_BxO)
        for _ in range(self.depth):
            h = h + nn.Dense(self.width)(nn.gelu(nn.LayerNorm()(h)))
        return nn.Dense(HORIZON * 2)(nn.gelu(h)).reshape(-1, HORIZON, 2)


T_DIFF = 100


def _alpha_bars() -> np.ndarray:
    """DP's squaredcos_cap_v2 schedule: cumulative products of (1 − β_t), β capped at 0.999."""
    f = lambda t: np.cos((t / T_DIFF + 0.008) / 1.008 * np.pi / 2) ** 2
    t = np.arange(T_DIFF)
    betas = np.minimum(1 - f(t + 1) / f(t), 0.999)
    return np.cumprod(1 - betas)


class Denoiser(nn.Module):
    """Residual MLP ε-predictor on (noisy chunk, stacked obs, diffusion step)."""

    width: int = 512
    depth: int = 4

    @nn.compact
    def __call__(self, x_BxO: jax.Array, a_BxHx2: jax.Array, t_B: jax.Array) -> jax.Array:
        freqs = jnp.exp(-jnp.arange(32) * jnp.log(1e4) / 31)
        emb = t_B[:, None].astype(jnp.float32) * freqs[None]
        emb = jnp.concatenate([jnp.sin(emb), jnp.cos(emb)], -1)
        h = nn.Dense(self.width)(jnp.concatenate([x_BxO, a_BxHx2.reshape(len(x_BxO), -1), emb], -1))
        for _ in range(self.depth):
            h = h + nn.Dense(self.width)(nn.gelu(nn.LayerNorm()(h)))
        return nn.Dense(HORIZON * 2)(nn.gelu(h)).reshape(-1, HORIZON, 2)


def ddpm_sample(model: Denoiser, params, x_BxO: jax.Array, key: jax.Array) -> jax.Array:
    """DDPM ancestral sampling (fixed_small variance, x0 clipped to [−1, 1]) as one scan."""
    ab = jnp.asarray(_alpha_bars(), jnp.float32)
    ab_prev = jnp.concatenate([jnp.ones(1), ab[:-1]])
    beta = 1 - ab / ab_prev
    key_init, key_steps = jax.random.split(key)
    a = jax.random.normal(key_init, (x_BxO.shape[0], HORIZON, 2))

    def body(a, t):
        eps = model.apply(params, x_BxO, a, jnp.full((x_BxO.shape[0],), t))
        x0 = jnp.clip((a - jnp.sqrt(1 - ab[t]) * eps) / jnp.sqrt(ab[t]), -1, 1)
        mean = (jnp.sqrt(ab_prev[t]) * beta[t] * x0 + jnp.sqrt(1 - beta[t]) * (1 - ab_prev[t]) * a) / (
            1 - ab[t]
        )
        var = beta[t] * (1 - ab_prev[t]) / (1 - ab[t])
        z = jax.random.normal(jax.random.fold_in(key_steps, t), a.shape)
        return mean + jnp.sqrt(var) * z * (t > 0), None

    a, _ = jax.lax.scan(body, a, jnp.arange(T_DIFF - 1, -1, -1))
    return a


def train(x: np.ndarray, y: np.ndarray, steps: int, batch: int, lr: float, diffusion: bool, seed: int = 0):
    """MSE behaviour cloning (or ε-prediction) with AdamW and a cosine schedule; returns (model, params, loss)."""
    model = Denoiser() if diffusion else MLP()
    key = jax.random.PRNGKey(seed)
    key_init, key_data = jax.random.split(key)
    if diffusion:
        params = model.init(key_init, jnp.zeros((1, x.shape[1])), jnp.zeros((1, HORIZON, 2)), jnp.zeros(1))
    else:
        params = model.init(key_init, jnp.zeros((1, x.shape[1])))
    ab = jnp.asarray(_alpha_bars(), jnp.float32)
    opt = optax.adamw(optax.warmup_cosine_decay_schedule(0.0, lr, 200, steps), weight_decay=1e-6)
    opt_state = opt.init(params)
    x_j, y_j = jnp.asarray(x), jnp.asarray(y)

    @jax.jit
    def step(params, opt_state, key):
        key_idx, key_t, key_eps = jax.random.split(key, 3)
        idx = jax.random.randint(key_idx, (batch,), 0, x_j.shape[0])

        def loss_fn(p):
            if not diffusion:
                return jnp.mean((model.apply(p, x_j[idx]) - y_j[idx]) ** 2)
            t = jax.random.randint(key_t, (batch,), 0, T_DIFF)
            eps = jax.random.normal(key_eps, (batch, HORIZON, 2))
            noisy = jnp.sqrt(ab[t])[:, None, None] * y_j[idx] + jnp.sqrt(1 - ab[t])[:, None, None] * eps
            return jnp.mean((model.apply(p, x_j[idx], noisy, t) - eps) ** 2)

        loss, grads = jax.value_and_grad(loss_fn)(params)
        updates, opt_state = opt.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    losses = []
    for i in range(steps):
        params, opt_state, loss = step(params, opt_state, jax.random.fold_in(key_data, i))
        losses.append(loss)
    return model, params, float(np.mean(jax.device_get(losses[-100:])))


def evaluate(model: nn.Module, params, obs_norm: MinMax, act_norm: MinMax, seeds: Sequence[int]) -> dict:
    """Rolls the chunked policy out on `seeds` in lock-step; returns mean score and success."""
    envs = BatchedEnv(lambda: PushTEnv(legacy=True), len(seeds))
    obs = envs.reset(seeds)
    hist = np.stack([obs, obs], 1)
    if isinstance(model, Denoiser):
        sample = jax.jit(lambda p, x, k: ddpm_sample(model, p, x, k))
        apply = lambda p, x: sample(p, x, jax.random.fold_in(jax.random.PRNGKey(1), envs.length.max()))
    else:
        apply = jax.jit(model.apply)
    for _ in range(0, envs.max_steps, N_ACT):
        x = obs_norm.fwd(hist).reshape(len(seeds), -1).astype(np.float32)
        chunk = act_norm.inv(np.asarray(apply(params, x)))
        for k in range(1, 1 + N_ACT):
            obs, _, done, info = envs.step(np.clip(chunk[:, k], 0, 512))
            hist = np.stack([hist[:, 1], obs], 1)
        if done.all():
            break
    return {"mean_score": float(info["score"].mean()), "success_rate": float(info["success"].mean())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n_demos", type=int, default=200)
    ap.add_argument("--style", type=int, default=None, help="force one style (default: the seed's)")
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--model", choices=["mlp", "diffusion"], default="mlp", help="deterministic BC or DDPM")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--test_seeds", default="100000:100050")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--n_train_eval", type=int, default=20, help="training seeds re-evaluated")
    ap.add_argument("--out", default="")
    ap.add_argument("--save", default="", help="pickle the trained params and normalisers here")
    args = ap.parse_args()

    t0 = time.time()
    demos = collect(range(args.n_demos), args.style, args.workers)
    t_collect = time.time() - t0
    print(f"collected {len(demos)} demos in {t_collect:.0f} s", flush=True)
    x, y = windows(demos)
    obs_norm, act_norm = MinMax(x.reshape(-1, 20)), MinMax(y)
    xn = obs_norm.fwd(x.reshape(len(x), N_OBS, 20)).reshape(len(x), -1).astype(np.float32)
    yn = act_norm.fwd(y).astype(np.float32)
    t1 = time.time()
    model, params, loss = train(xn, yn, args.steps, args.batch, args.lr, args.model == "diffusion")
    t_train = time.time() - t1
    print(f"trained {args.steps} steps in {t_train:.0f} s, loss {loss:.5f}", flush=True)
    if args.save:
        with open(args.save, "wb") as f:
            pickle.dump({"params": jax.device_get(params), "obs": obs_norm, "act": act_norm}, f)
    a, b = (int(v) for v in args.test_seeds.split(":"))
    test = evaluate(model, params, obs_norm, act_norm, range(a, b))
    train_eval = evaluate(model, params, obs_norm, act_norm, range(0, min(args.n_train_eval, args.n_demos)))
    result = {
        "n_demos": args.n_demos,
        "style": args.style,
        "model": args.model,
        "n_samples": len(x),
        "expert_success_train": float(np.mean([d["success"] for d in demos])),
        "steps": args.steps,
        "final_loss": loss,
        "collect_s": t_collect,
        "train_s": t_train,
        "test": test,
        "train_seeds_eval": train_eval,
    }
    print(json.dumps(result, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
