"""Push-T chunk teacher: DP's diffusion policy (2 obs steps, horizon 16, 8 executed, 100 DDPM steps).

    python -m experiments train --config experiments/configs/pusht_teacher.py:cpu

Reads demos from `data.path` (make them with `collect_demos --config experiments/configs/pusht.py`);
writes checkpoints, metrics.jsonl and train_summary.json under `run_dir`.

Variants (the base is DP's; each lists its departures in `deviations`):
  paper    DP's U-Net in fp32, batch 256, lr 1e-4, 3000 epochs' worth of steps. Hours on one GPU.
  gpu      DP's U-Net in bf16, 30k steps: ~5 min on one H100, test score ~0.95 on 500 expert demos.
  cpu      DP's U-Net at 1/8 width, lr 1e-3, 4000 steps: ~10 min on 2 CPU cores, test score ~0.65.
  cpu_mlp  a residual MLP (the RoboMimic CPU teachers), 20k steps.
  smoke    a tiny MLP for tests (seconds).
"""

import ml_collections

from experiments.configs.common import deviate, env_fields, eval_fields, mlp, unet

VARIANTS = ("paper", "gpu", "cpu", "cpu_mlp", "smoke")


def data_fields(path: str) -> ml_collections.ConfigDict:
    """Which episodes a policy trains on. `format`: "replay" (our store), "dp_zarr" (DP's Push-T zarr) or
    "robomimic_hdf5" (obs_keys () = DP's, filter_key a mask/ split); the other fields filter the store
    (defaults keep every episode whole)."""
    return ml_collections.ConfigDict(
        {
            "path": path,
            "format": "replay",
            "max_episodes": 0,  # the first n episodes (0 = all)
            "obs_keys": (),
            "filter_key": "",
            "abs_action": False,  # train on absolute actions (robomimic)
            "min_score": 0.0,  # keep episodes whose recorded score reaches it
            "extra_paths": (),  # further stores whose episodes join whole
            "add_run_demos": False,  # the pipeline adds the run's expert demos to extra_paths
            "stall_tail_steps": 0,  # drop this many final steps of episodes the stall rule stopped
            "min_episode_steps": 1,  # ... and episodes left shorter than this
            "drop_still_px": 0.0,  # drop windows where obs dims still_dims move less than this ...
            "still_steps": 8,  # ... over this many steps (0 px = keep all)
            "still_dims": (18, 19),
        }
    )


def base_config() -> ml_collections.ConfigDict:
    """DP's Push-T low-dim diffusion policy, as the paper's teacher (SPEC §1, §3)."""
    c = ml_collections.ConfigDict()
    c.task = "pusht"
    c.run_dir = "runs/pusht_teacher"
    c.data = data_fields("runs/pusht_demos_default/demos.zarr")
    c.policy = ml_collections.ConfigDict(
        {
            "n_obs_steps": 2,
            "horizon": 16,
            "n_action_steps": 8,
            "action_offset": 1,  # DP's oa_step_convention: the first executed action is slot n_obs_steps - 1
            "context": 0,
            "context_mode": "film",
            "context_noise": 0.0,
            "action_origin": (),  # obs dims the chunk is predicted relative to; () = absolute
        }
    )
    c.diffusion = ml_collections.ConfigDict(
        {
            "num_train_steps": 100,
            "beta_schedule": "squaredcos_cap_v2",
            "sampler": "ddpm",
            "num_inference_steps": 100,
            "clip_sample": True,
            "init_noise_scale": 1.0,
            "train_timesteps": "all",  # or "sampler": only the levels its own sampler visits
        }
    )
    c.model = unet()
    c.train = ml_collections.ConfigDict(
        {
            "seed": 0,
            "batch_size": 256,
            "num_epochs": 0,  # > 0: num_steps = epochs × windows / batch, validated every ~10%
            "num_steps": 300_000,
            "lr": 1e-4,
            "weight_decay": 1e-6,
            "betas": (0.95, 0.999),
            "warmup_steps": 500,
            "grad_clip": 0.0,
            "ema_power": 0.75,
            "ema_max": 0.9999,
            "steps_per_call": 100,
            "eval_every": 25_000,
            "ckpt_every": 5000,
            "patience": 0,  # early stopping: validations without a new best before it stops (0 = never)
            "trainable": "all",  # or "new": only what a warm start (init_from) added
            # metric writers: metrics.jsonl always, plus "tensorboard" and/or "wandb" (the [loggers] extra)
            "writers": ("jsonl",),
        }
    )
    c.env = env_fields()  # or "mjx": the MJX twin
    c.eval = eval_fields()
    c.eval.val_episodes = 50
    c.init_from = ""  # a checkpoint folder whose EMA params start this policy (a warm start)
    # data parallelism over a device mesh (docs/multi_gpu.md)
    c.mesh = ml_collections.ConfigDict({"enabled": False, "data": -1, "dataset": "auto"})
    c.deviations = ()
    return c


def get_config(arg: str = "cpu") -> ml_collections.ConfigDict:
    if arg not in VARIANTS:
        raise ValueError(f"unknown variant {arg!r}; valid: {VARIANTS}")
    c = base_config()
    c.run_dir = f"runs/pusht_teacher_{arg}"
    if arg == "gpu":
        deviate(c, "model.dtype", "bfloat16", "scale", "bf16 compute: the U-Net trains ~2x faster on Hopper")
        deviate(c, "model.resample_impl", "matmul", "scale", "the same sums as DP's stride-2 convs, faster")
        deviate(c, "train.num_steps", 30_000, "scale", "fits a 30-minute device session")
        c.train.eval_every = 5000
    elif arg == "cpu":
        deviate(c, "model", unet((32, 64, 128), 128, "float32", "matmul"), "scale",
                "DP's U-Net at 1/8 width: XLA:CPU convs are slow (SPEC §3)")  # fmt: skip
        deviate(c, "train.lr", 1e-3, "scale", "a small net trained for few steps")
        deviate(c, "train.num_steps", 4000, "scale", "fits the 30-minute CPU main job")
        c.train.eval_every, c.train.ckpt_every, c.train.steps_per_call = 2000, 1000, 50
        c.eval.val_episodes = 20
    elif arg == "cpu_mlp":
        deviate(c, "model", mlp(), "scale", "a residual MLP: XLA:CPU convs are slow (SPEC §3)")
        deviate(c, "train.lr", 3e-4, "scale", "a small net trained for few steps")
        deviate(c, "train.num_steps", 20_000, "scale", "CPU time")
        c.train.eval_every, c.train.ckpt_every = 5000, 1000
        c.eval.val_episodes = 20
    elif arg == "smoke":
        c.model = mlp(64, 1)
        c.train.num_steps, c.train.steps_per_call = 40, 10
        c.train.eval_every, c.train.ckpt_every = 20, 20
        c.train.batch_size = 32
        c.diffusion.num_inference_steps = 10
        c.eval.val_episodes = 2
        c.eval.max_steps = 100  # a third of the task's episode: the code paths, not the scores
    return c
