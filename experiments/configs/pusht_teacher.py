"""Push-T chunk teacher (DP defaults: 2 obs steps, horizon 16, 8 executed actions, 100 DDPM steps).

    python -m experiments train --config experiments/configs/pusht_teacher.py:cpu

Variants:
  cpu    DP's U-Net at 1/8 of its widths (down_dims 32/64/128, 1.39M parameters), lr 1e-3, 8000 steps:
         test score 0.817 ± 0.060 (57% success, 100 seeds), 15:27 wall for the whole `train` command on
         the 2-core CPU, alone, with its stride-2 convs as matmuls (results/cpu_2core_unet_teacher_s29/;
         18:48 and 0.817 with lax.conv ones, results/cpu_2core_unet_teacher/).
  cpu_mlp  the former CPU teacher, a residual MLP with a condition encoder (encode_cond), 20k steps; it
         stays the teacher of the RoboMimic CPU pipelines (lift/can/square_s2l.py:cpu) and of
         pusht_s2l.py:cpu_mlp (pusht_s2l.py:cpu, the main job, trains the `cpu` U-Net for 4000 steps).
         Measured before the encoder was added: 0.502 ± 0.074 (5% success) after 20k steps; with it, 10k steps in the CPU pipeline
         scored 0.414 ± 0.065 (results/cpu_2core/report.json). A/B at 10k steps (test seeds,
         results/cpu_2core_unet_teacher/): lr 1e-3 0.444, 1000 demos 0.438, horizon 32 (16 executed)
         0.268; relative actions, one expert style and noise-injected demos did not help at 5k steps
         (results/cpu_2core/teacher_search_ab.json).
  gpu    DP's 65.8M-parameter U-Net in bf16 compute, its stride-2 convs as matmuls (below), 30k steps. On
         500 expert demos (the `:gpu` pipeline's, `collect_demos --config experiments/configs/pusht.py:default
         --config.demos.num_episodes=500`): test score on 100 seeds 0.949 ± 0.028 (82% success) after
         329 s of training on one H100 (results/gpu_h100_s33); 0.944 ± 0.030 after 316 s on one H200,
         with cuDNN's convs (results/gpu_h200_s30). On 200 demos: 0.890 ±
         0.050 (74%) after 324 s on one H100 (results/gpu_h100_s29), 0.906 ± 0.046 on one H200; 12k
         steps on an H100 gave 0.885 ± 0.049.
  paper  DP's exact hyperparameters (U-Net fp32, batch 256, lr 1e-4, 3000 epochs' worth of steps).
  smoke  a tiny MLP for tests (seconds).
Reads demos from `data.path` (make them with `collect_demos`); writes checkpoints, metrics.jsonl and
train_summary.json under `run_dir`.
"""

import ml_collections

from experiments.configs.eval import eval_options

VARIANTS = ("cpu", "cpu_mlp", "gpu", "paper", "smoke")


def base_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.task = "pusht"
    c.run_dir = "runs/pusht_teacher"
    # format: "replay" (our store), "dp_zarr" (DP's pusht_cchi_v7_replay.zarr, e.g. the public human demos)
    # or "robomimic_hdf5" (a robomimic low_dim.hdf5: obs_keys, () = DP's; filter_key, a mask/ split, "" =
    # all demos); abs_action: train on absolute actions (a replay store's data/abs_action, or robomimic's
    # deltas converted through robosuite's controller)
    c.data = ml_collections.ConfigDict(
        {
            "path": "runs/pusht_demos_default/demos.zarr",
            "format": "replay",
            "max_episodes": 0,
            "obs_keys": (),
            "filter_key": "",
            "abs_action": False,
        }
    )
    c.policy = ml_collections.ConfigDict(
        {
            "n_obs_steps": 2,
            "horizon": 16,
            "n_action_steps": 8,
            "action_offset": 1,
            "context": 0,
            "context_mode": "film",
            "context_noise": 0.0,
            # obs dims the chunk is predicted relative to ((18, 19) = Push-T's agent position); () = absolute
            "action_origin": (),
        }
    )
    c.diffusion = ml_collections.ConfigDict(
        {
            "num_train_steps": 100,
            "beta_schedule": "squaredcos_cap_v2",
            "sampler": "ddpm",
            "num_inference_steps": 100,
            "clip_sample": True,
            # the sampler starts from this × N(0, I) (1 = as published; PolicySpec.init_noise_scale)
            "init_noise_scale": 1.0,
            # the loss's noise levels: "all" (DP's) or "sampler", the timesteps its own sampler visits
            # (PolicySpec.train_timesteps)
            "train_timesteps": "all",
        }
    )
    c.model = ml_collections.ConfigDict(
        {
            "kind": "mlp",
            "width": 512,
            "num_blocks": 4,
            "step_embed_dim": 128,
            "encode_cond": True,  # condition MLP feeding the input layer too: val 0.36 vs 0.20 at 5k steps
            "dtype": "float32",
        }
    )
    c.train = ml_collections.ConfigDict(
        {
            "seed": 0,
            "batch_size": 256,
            "num_steps": 20_000,
            "lr": 1e-4,
            "weight_decay": 1e-6,
            "betas": (0.95, 0.999),
            "warmup_steps": 500,
            "grad_clip": 0.0,
            "ema_power": 0.75,
            "ema_max": 0.9999,
            "steps_per_call": 100,
            "eval_every": 5000,
            "ckpt_every": 1000,
            # "all" parameters, or only the "new" ones a warm start (init_from) added: the grown rows of
            # its kernels (the student's context inputs), every weight carried over staying frozen
            "trainable": "all",
        }
    )
    # backend: "pymunk" (DP's env, default) or "mjx" (the MJX twin, evaluated as one jitted scan);
    # physics: the twin's PhysicsParams overrides, e.g. "iterations=10" or "timestep=0.02" ("" = the
    # tuned model, one solver iteration: results/mjx_cpu/NOTE.md)
    c.env = ml_collections.ConfigDict({"backend": "pymunk", "physics": ""})
    c.eval = ml_collections.ConfigDict(
        {
            "val_episodes": 20,
            "val_seed_start": 200_000,
            # validation decides by mode seeking too: N candidates per decision (0 = one sample) and d
            "val_candidates": 0,
            "val_mode_coef": 0.5,
            "val_pick": "density",  # or "farthest" (eval.rollout.PICKS)
            # what `eval` reads (episodes, noise, and its eval-only options: another sampler, seeds,
            # which checkpoint, mode seeking, ...), as in the eval command's own config
            **eval_options().to_dict(),
        }
    )
    # Data parallelism over a device mesh (docs/multi_gpu.md): data = devices on the `data` axis, -1 = all;
    # dataset = "auto" | "replicated" | "sharded" (rows split over devices; "auto" shards across hosts).
    c.mesh = ml_collections.ConfigDict({"enabled": False, "data": -1, "dataset": "auto"})
    return c


def unet_model(
    down_dims: tuple[int, ...], step_embed_dim: int, dtype: str, resample_impl: str = "xla"
) -> ml_collections.ConfigDict:
    """DP's ConditionalUnet1D (kernel 5, 8 groups) at the given widths; `resample_impl` is how its stride-2
    convs run ("xla" or "matmul": the same params and sums, see models.unet.Downsample1d)."""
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


def get_config(arg: str = "cpu") -> ml_collections.ConfigDict:
    if arg not in VARIANTS:
        raise ValueError(f"unknown variant {arg!r}; valid: {VARIANTS}")
    c = base_config()
    c.run_dir = f"runs/pusht_teacher_{arg}"
    if arg == "cpu":
        # DP's U-Net at 1/8 of its widths (1.39M parameters, 0.14-0.19 s per batch-256 step on 2 cores): its
        # temporal convolutions learn Push-T far faster per CPU-second than a residual MLP. Its stride-2
        # convs run as matmuls: on the 2-core CPU a batch-256 train step takes 146 ms against 180-190 ms
        # with lax.conv, and a batch-400 100-step sample 6.2 s against 7.7-7.8 s (results/cpu_2core_resample)
        c.model = unet_model((32, 64, 128), 128, "float32", resample_impl="matmul")
        c.train.lr = 1e-3
        c.train.num_steps, c.train.eval_every, c.train.steps_per_call = 8000, 4000, 50
    elif arg == "cpu_mlp":
        c.train.lr = 3e-4  # the small MLP trains for far fewer steps than DP's U-Net; a higher lr pays
    elif arg in ("gpu", "paper"):
        # `gpu` runs the four stride-2 convs as one matmul each: the same sums (chunks within 4e-5 of the
        # cuDNN layout's), faster in every benchmark on Hopper: 16 fused train steps 4.53 vs 4.70 ms and a
        # batch-16 sample 34.7 vs 38.1 ms on an H200 (batch 1600 even, 316 vs 318 ms; results/gpu_h200_s30),
        # a batch-1 sample 24.5-24.9 vs 27.7-28.0 ms on an H100 (results/gpu_h100_s29). Its pipeline runs
        # in results/gpu_* were made with the cuDNN layout (--config.teacher.model.resample_impl=xla).
        # `paper` keeps cuDNN's, unmeasured in fp32.
        c.model = unet_model(
            (256, 512, 1024),
            256,
            "bfloat16" if arg == "gpu" else "float32",
            resample_impl="matmul" if arg == "gpu" else "xla",
        )
        c.train.num_steps = 30_000 if arg == "gpu" else 300_000
        c.train.eval_every = 5000 if arg == "gpu" else 25_000
        c.eval.val_episodes = 50
    elif arg == "smoke":
        c.model.width, c.model.num_blocks = 64, 1
        c.train.num_steps, c.train.steps_per_call = 40, 10
        c.train.eval_every, c.train.ckpt_every = 20, 20
        c.train.batch_size = 32
        c.diffusion.num_inference_steps = 10
        c.eval.val_episodes = 2
    return c
