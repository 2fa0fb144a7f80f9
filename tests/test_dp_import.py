"""DP checkpoint import: a torch U-Net with DP's module layout, saved in DP's file format, imported and compared."""

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

torch = pytest.importorskip("torch")
dill = pytest.importorskip("dill")
omegaconf = pytest.importorskip("omegaconf")
nn = torch.nn

from s2l_jax.diffusion import make_schedule  # noqa: E402
from s2l_jax.diffusion.sampling import ddpm_sample  # noqa: E402
from s2l_jax.pipeline.dp_import import (  # noqa: E402
    BlockedGlobalWarning,
    RestrictedUnpickler,
    import_dp,
    load_dp_checkpoint,
)
from s2l_jax.train.checkpoint import load_policy  # noqa: E402

BASE = pytest.importorskip("experiments.configs.pusht_teacher").get_config("gpu")  # what the CLI passes

LOWDIM = "diffusion_policy.policy.diffusion_unet_lowdim_policy.DiffusionUnetLowdimPolicy"

# DP's lowdim noise scheduler (its configs' defaults)
DP_DDPM_SCHEDULER = {
    "_target_": "diffusers.schedulers.scheduling_ddpm.DDPMScheduler",
    "num_train_timesteps": 100,
    "beta_start": 0.0001,
    "beta_end": 0.02,
    "beta_schedule": "squaredcos_cap_v2",
    "variance_type": "fixed_small",
    "clip_sample": True,
    "prediction_type": "epsilon",
}
SMALL = (32, 64, 128)


# ---- a torch U-Net with DP's submodule names (written for this test) ------------------------------


class TorchConvBlock(nn.Module):
    def __init__(self, c_in, c_out, k, groups):
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(c_in, c_out, k, padding=k // 2), nn.GroupNorm(groups, c_out), nn.Mish()
        )

    def forward(self, x):
        return self.block(x)


class TorchResBlock(nn.Module):
    def __init__(self, c_in, c_out, cond_dim, k, groups):
        super().__init__()
        self.c_out = c_out
        self.blocks = nn.ModuleList(
            [TorchConvBlock(c_in, c_out, k, groups), TorchConvBlock(c_out, c_out, k, groups)]
        )
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.residual_conv = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x, cond):
        out = self.blocks[0](x)
        film = self.cond_encoder(cond).reshape(x.shape[0], 2, self.c_out, 1)
        out = film[:, 0] * out + film[:, 1]
        return self.blocks[1](out) + self.residual_conv(x)


class TorchDown(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.conv = nn.Conv1d(c, c, 3, 2, 1)

    def forward(self, x):
        return self.conv(x)


class TorchUp(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.conv = nn.ConvTranspose1d(c, c, 4, 2, 1)

    def forward(self, x):
        return self.conv(x)


class TorchStepEmb(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.dim = dim

    def forward(self, t):
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half, dtype=torch.float32) * -(math.log(10000) / (half - 1)))
        arg = t.float()[:, None] * freqs[None]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class TorchUnet(nn.Module):
    def __init__(self, input_dim, global_cond_dim, down_dims=SMALL, k=5, groups=8, dsed=64):
        super().__init__()
        self.diffusion_step_encoder = nn.Sequential(
            TorchStepEmb(dsed), nn.Linear(dsed, 4 * dsed), nn.Mish(), nn.Linear(4 * dsed, dsed)
        )
        cond = dsed + global_cond_dim
        dims = [input_dim, *down_dims]
        pairs = list(itertools.pairwise(dims))
        res = lambda a, b: TorchResBlock(a, b, cond, k, groups)
        self.down_modules = nn.ModuleList(
            nn.ModuleList([res(a, b), res(b, b), TorchDown(b) if i < len(pairs) - 1 else nn.Identity()])
            for i, (a, b) in enumerate(pairs)
        )
        self.mid_modules = nn.ModuleList([res(dims[-1], dims[-1]), res(dims[-1], dims[-1])])
        self.up_modules = nn.ModuleList(
            nn.ModuleList([res(2 * b, a), res(a, a), TorchUp(a)]) for a, b in reversed(pairs[1:])
        )
        self.final_conv = nn.Sequential(
            TorchConvBlock(down_dims[0], down_dims[0], k, groups), nn.Conv1d(down_dims[0], input_dim, 1)
        )

    def forward(self, x_bha, t, global_cond):
        x = x_bha.moveaxis(-1, -2)
        g = torch.cat([self.diffusion_step_encoder(t), global_cond], dim=-1)
        skips = []
        for r1, r2, down in self.down_modules:
            x = r2(r1(x, g), g)
            skips.append(x)
            x = down(x)
        for m in self.mid_modules:
            x = m(x, g)
        for r1, r2, up in self.up_modules:
            x = up(r2(r1(torch.cat([x, skips.pop()], dim=1), g), g))
        return self.final_conv(x).moveaxis(-1, -2)


# ---- DP-format checkpoints ------------------------------------------------------------------------


def robomimic_task_cfg(task, obs_dim, action_dim, abs_action=True, name=None, with_abs_field=True):
    """The `task` node of a DP robomimic low-dim cfg (the fields DP's task yaml files have)."""
    suffix = "_abs" if abs_action else ""
    keys = ["object", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"]
    node = {
        "name": name or f"{task}_lowdim",
        "obs_dim": obs_dim,
        "action_dim": action_dim,
        "keypoint_dim": 3,
        "obs_keys": keys,
        "task_name": task,
        "dataset_type": "ph",
        "dataset_path": "data/robomimic/datasets/${task.task_name}/${task.dataset_type}/low_dim"
        + suffix
        + ".hdf5",
        "env_runner": {
            "_target_": "diffusion_policy.env_runner.robomimic_lowdim_runner.RobomimicLowdimRunner",
            "dataset_path": "${task.dataset_path}",
            "obs_keys": "${task.obs_keys}",
            "n_obs_steps": "${n_obs_steps}",
            "n_action_steps": "${eval:'${n_action_steps}+${n_latency_steps}'}",
            "max_steps": 400,
            "output_dir": "data/outputs/${now:%Y.%m.%d}",
        },
        "dataset": {
            "_target_": "diffusion_policy.dataset.robomimic_replay_lowdim_dataset.RobomimicReplayLowdimDataset",
            "dataset_path": "${task.dataset_path}",
            "horizon": "${horizon}",
            "pad_before": "${eval:'${n_obs_steps}-1+${n_latency_steps}'}",
            "pad_after": "${eval:'${n_action_steps}-1'}",
            "obs_keys": "${task.obs_keys}",
        },
    }
    if with_abs_field:
        node["abs_action"] = abs_action
        node["env_runner"]["abs_action"] = "${task.abs_action}"
        node["dataset"]["abs_action"] = "${task.abs_action}"
    return node


def make_cfg(
    obs_dim,
    action_dim,
    n_obs=2,
    horizon=16,
    n_act=8,
    down_dims=SMALL,
    target=LOWDIM,
    task=None,
    kernel_size=5,
    **policy_kw,
):
    cfg = {
        "_target_": "diffusion_policy.workspace.train_diffusion_unet_lowdim_workspace.TrainDiffusionUnetLowdimWorkspace",
        "task_name": "pusht_lowdim" if task is None else "${task.name}",
        "obs_dim": obs_dim if task is None else "${task.obs_dim}",
        "action_dim": action_dim if task is None else "${task.action_dim}",
        "horizon": horizon,
        "n_obs_steps": n_obs,
        "n_action_steps": n_act,
        "n_latency_steps": 0,
        "obs_as_global_cond": True,
        "policy": {
            "_target_": target,
            "model": {
                "_target_": "diffusion_policy.model.diffusion.conditional_unet1d.ConditionalUnet1D",
                "input_dim": "${action_dim}",
                "global_cond_dim": obs_dim * n_obs,
                "diffusion_step_embed_dim": 64,
                "down_dims": list(down_dims),
                "kernel_size": kernel_size,
                "n_groups": 8,
                "cond_predict_scale": True,
            },
            "noise_scheduler": dict(DP_DDPM_SCHEDULER),
            "horizon": "${horizon}",
            "obs_dim": "${obs_dim}",
            "action_dim": "${action_dim}",
            "n_action_steps": "${n_action_steps}",
            "n_obs_steps": "${n_obs_steps}",
            "num_inference_steps": 100,
            "obs_as_global_cond": "${obs_as_global_cond}",
            "oa_step_convention": True,
            **policy_kw,
        },
    }
    if task is not None:
        cfg["task"] = task
    for key in [k for k, v in cfg["policy"].items() if v is None]:  # None: the field is left out
        del cfg["policy"][key]
    for key in [k for k, v in cfg["policy"]["model"].items() if v is None]:
        del cfg["policy"]["model"][key]
    return omegaconf.OmegaConf.create(cfg)


def save_dp_ckpt(path, obs_dim, action_dim, n_obs=2, seed=0, state_dicts=None, pickles=None, **cfg_kw):
    torch.manual_seed(seed)
    down_dims = cfg_kw.get("down_dims", SMALL)
    k = cfg_kw.get("kernel_size", 5) or 3  # kernel_size=None leaves it out of the cfg: DP's default, 3
    net = TorchUnet(action_dim, obs_dim * n_obs, down_dims=down_dims, k=k)
    sd = {f"model.{k}": v for k, v in net.state_dict().items()}
    rng = np.random.default_rng(seed)
    for field, dim in (("obs", obs_dim), ("action", action_dim)):
        lo, hi = rng.uniform(0, 100, dim), rng.uniform(200, 500, dim)
        scale = 2 / (hi - lo)
        stats = {"min": lo, "max": hi, "mean": (lo + hi) / 2, "std": (hi - lo) / 4}
        sd[f"normalizer.params_dict.{field}.scale"] = torch.tensor(scale, dtype=torch.float32)
        sd[f"normalizer.params_dict.{field}.offset"] = torch.tensor(-1 - scale * lo, dtype=torch.float32)
        for k, v in stats.items():
            sd[f"normalizer.params_dict.{field}.input_stats.{k}"] = torch.tensor(v, dtype=torch.float32)
    sd["mask_generator._dummy_variable"] = torch.zeros(0)
    if state_dicts is None:
        state_dicts = {"model": sd, "ema_model": sd, "optimizer": {}}
    payload = {
        "cfg": make_cfg(obs_dim, action_dim, n_obs=n_obs, **cfg_kw),
        "state_dicts": state_dicts(sd) if callable(state_dicts) else state_dicts,
        "pickles": {} if pickles is None else pickles,
    }
    torch.save(payload, path, pickle_module=dill)
    return net


def rel_err(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.abs(a - b).max() / np.abs(b).max())


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    # Two torch threads next to XLA's on 2 cores spin against each other: ~0.9 s per tiny forward vs 10 ms.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_torch_reference_has_dp_parameter_count():
    net = TorchUnet(2, 40, down_dims=(256, 512, 1024), dsed=256)  # DP's Push-T U-Net
    assert sum(p.numel() for p in net.parameters()) == 65_783_298


LAYOUTS = {
    "pusht": dict(obs_dim=20, action_dim=2, n_obs=2),
    "square_abs": dict(obs_dim=23, action_dim=10, n_obs=2, task=robomimic_task_cfg("square", 23, 10)),
}
DIMS = ("obs_dim", "action_dim", "n_obs")


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    out = {}
    for name, lay in LAYOUTS.items():
        d = tmp_path_factory.mktemp(name)
        net = save_dp_ckpt(d / "epoch=0100.ckpt", **lay)
        ckpt_dir = import_dp(d / "epoch=0100.ckpt", d / "imported", BASE).out_dir
        out[name] = (net.eval(), ckpt_dir, {k: lay[k] for k in DIMS})
    return out


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_forward_matches_torch(imported, layout):
    net, ckpt_dir, lay = imported[layout]
    policy, params, _ = load_policy(ckpt_dir)
    rng = np.random.default_rng(1)
    x = rng.standard_normal((4, 16, lay["action_dim"])).astype(np.float32)
    t = np.array([0, 7, 50, 99])
    cond = rng.standard_normal((4, lay["obs_dim"] * lay["n_obs"])).astype(np.float32)
    ours = policy.model.apply({"params": params}, jnp.asarray(x), jnp.asarray(t), jnp.asarray(cond))
    with torch.no_grad():
        ref = net(torch.from_numpy(x), torch.from_numpy(t), torch.from_numpy(cond)).numpy()
    err = rel_err(ours, ref)
    print(f"{layout}: forward relative error {err:.2e}")
    assert err <= 1e-5


def torch_cosine_alphas_cumprod(T):
    ab = lambda s: math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2
    betas = torch.tensor([min(1 - ab((i + 1) / T) / ab(i / T), 0.999) for i in range(T)], dtype=torch.float32)
    return torch.cumprod(1.0 - betas, dim=0)


def torch_ddpm(net, cond, x_init, step_noise, T=100):
    """DDPM with epsilon prediction, fixed_small variance, clipping (diffusers' step formulas)."""
    ac = torch_cosine_alphas_cumprod(T)
    x = x_init
    with torch.no_grad():
        for i, t in enumerate(range(T - 1, -1, -1)):
            eps = net(x, torch.full((x.shape[0],), t), cond)
            a_t = ac[t]
            a_prev = ac[t - 1] if t > 0 else torch.tensor(1.0)
            cur_alpha = a_t / a_prev
            cur_beta = 1 - cur_alpha
            x0 = ((x - (1 - a_t).sqrt() * eps) / a_t.sqrt()).clamp(-1, 1)
            mean = (a_prev.sqrt() * cur_beta / (1 - a_t)) * x0 + (
                cur_alpha.sqrt() * (1 - a_prev) / (1 - a_t)
            ) * x
            if t > 0:
                var = ((1 - a_prev) / (1 - a_t) * cur_beta).clamp(min=1e-20)
                mean = mean + var.sqrt() * step_noise[i]
            x = mean
    return x


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_full_ddpm_sample_matches_torch(imported, layout):
    net, ckpt_dir, lay = imported[layout]
    policy, params, _ = load_policy(ckpt_dir)
    shape = (3, 16, lay["action_dim"])
    cond = np.random.default_rng(2).standard_normal((3, lay["obs_dim"] * lay["n_obs"])).astype(np.float32)
    key = jax.random.key(3)
    z = np.asarray(jax.random.normal(key, (101, *shape), jnp.float32))  # ddpm_sample's noise layout
    apply = lambda x, t, c: policy.model.apply({"params": params}, x, t, c)
    ours = ddpm_sample(apply, jnp.asarray(cond), key, shape, make_schedule(100, "squaredcos_cap_v2"))
    ref = torch_ddpm(net, torch.from_numpy(cond), torch.tensor(z[0]), torch.tensor(z[1:])).numpy()
    err = float(np.abs(np.asarray(ours) - ref).max())
    print(f"{layout}: 100-step DDPM max abs error {err:.2e}")
    assert err <= 1e-3


def test_round_trip_spec_and_eval(tmp_path):
    from s2l_jax.envs.noise import NoiseConfig
    from s2l_jax.eval.run import EvalSetup, evaluate_policy

    save_dp_ckpt(
        tmp_path / "a.ckpt", 20, 2, n_obs=3, horizon=16, n_act=6, down_dims=(16, 32), num_inference_steps=4
    )
    policy, params, config = load_policy(import_dp(tmp_path / "a.ckpt", tmp_path / "imp", BASE))
    s = policy.spec
    assert (s.horizon, s.n_obs_steps, s.n_action_steps, s.action_offset) == (16, 3, 6, 2)
    assert (s.num_inference_steps, s.num_train_steps, s.sampler) == (4, 100, "ddpm")
    assert config.task == "pusht" and tuple(config.model.down_dims) == (16, 32)
    report = evaluate_policy(policy, params, EvalSetup("pusht", num_episodes=2), NoiseConfig())
    assert report is not None


@pytest.mark.parametrize(
    "target,match",
    [
        (
            "diffusion_policy.policy.diffusion_unet_hybrid_image_policy.DiffusionUnetHybridImagePolicy",
            "image",
        ),
        ("diffusion_policy.policy.diffusion_unet_image_policy.DiffusionUnetImagePolicy", "image"),
        (
            "diffusion_policy.policy.diffusion_transformer_lowdim_policy.DiffusionTransformerLowdimPolicy",
            "transformer",
        ),
    ],
)
def test_unsupported_policy_targets(tmp_path, target, match):
    save_dp_ckpt(tmp_path / "x.ckpt", 20, 2, down_dims=(16, 32), target=target)
    with pytest.raises(ValueError, match=rf"(?s){match}.*{target.rsplit('.', 1)[-1]}|{target}.*{match}"):
        import_dp(tmp_path / "x.ckpt", tmp_path / "out", BASE)


def test_missing_state_dicts(tmp_path):
    save_dp_ckpt(tmp_path / "x.ckpt", 20, 2, down_dims=(16, 32), state_dicts=lambda sd: {"optimizer": {}})
    with pytest.raises(ValueError, match=r"neither state_dicts\.ema_model nor state_dicts\.model"):
        import_dp(tmp_path / "x.ckpt", tmp_path / "out", BASE)


def test_falls_back_to_model_weights(tmp_path):
    save_dp_ckpt(tmp_path / "x.ckpt", 20, 2, down_dims=(16, 32), state_dicts=lambda sd: {"model": sd})
    assert (import_dp(tmp_path / "x.ckpt", tmp_path / "out", BASE).out_dir / "policy.json").exists()


def test_missing_and_mismatched_weights(tmp_path):
    def drop(sd):
        sd = dict(sd)
        del sd["model.mid_modules.0.cond_encoder.1.weight"]
        return {"ema_model": sd}

    save_dp_ckpt(tmp_path / "x.ckpt", 20, 2, down_dims=(16, 32), state_dicts=drop)
    with pytest.raises(ValueError, match=r"missing `model\.mid_modules\.0\.cond_encoder\.1\.weight`"):
        import_dp(tmp_path / "x.ckpt", tmp_path / "out", BASE)

    def bad_shape(sd):
        sd = dict(sd)
        sd["model.down_modules.0.0.blocks.0.block.0.weight"] = torch.zeros(16, 2, 3)
        return {"ema_model": sd}

    save_dp_ckpt(tmp_path / "y.ckpt", 20, 2, down_dims=(16, 32), state_dicts=bad_shape)
    with pytest.raises(
        ValueError, match=r"down_modules\.0\.0\.blocks\.0\.block\.0\.weight` has shape \(16, 2, 3\)"
    ):
        import_dp(tmp_path / "y.ckpt", tmp_path / "out2", BASE)


def test_obs_as_global_cond_false_and_missing_normalizer(tmp_path):
    save_dp_ckpt(tmp_path / "x.ckpt", 20, 2, down_dims=(16, 32), obs_as_global_cond=False)
    with pytest.raises(ValueError, match="obs_as_global_cond"):
        import_dp(tmp_path / "x.ckpt", tmp_path / "out", BASE)
    save_dp_ckpt(
        tmp_path / "y.ckpt",
        20,
        2,
        down_dims=(16, 32),
        state_dicts=lambda sd: {
            "ema_model": {k: v for k, v in sd.items() if "params_dict.action.scale" not in k}
        },
    )
    with pytest.raises(ValueError, match=r"missing `normalizer\.params_dict\.action\.scale`"):
        import_dp(tmp_path / "y.ckpt", tmp_path / "out2", BASE)


class _Evil:
    def __reduce__(self):
        return (print, ("PWNED",))


class _UnknownDict(dict):
    pass


def test_loader_blocks_arbitrary_globals(tmp_path, capsys):
    save_dp_ckpt(tmp_path / "x.ckpt", 20, 2, down_dims=(16, 32))
    ckpt = torch.load(tmp_path / "x.ckpt", weights_only=False)
    ckpt["pickles"] = {"evil": _Evil(), "unknown": _UnknownDict(a=[1, 2])}
    torch.save(ckpt, tmp_path / "evil.ckpt", pickle_module=dill)
    with pytest.warns(BlockedGlobalWarning) as record:
        loaded = load_dp_checkpoint(tmp_path / "evil.ckpt")
    assert any("`builtins.print`" in str(w.message) for w in record)
    assert any("_UnknownDict`" in str(w.message) for w in record)
    assert "PWNED" not in capsys.readouterr().out
    assert "blocked builtins.print" in repr(loaded["pickles"]["evil"])
    assert loaded["cfg"]["policy"]["horizon"] == 16
    assert loaded["pickles"]["unknown"]._mapping == {"a": [1, 2]}


def test_dill_type_table_gives_only_data_types():
    import io

    load = lambda name: RestrictedUnpickler(
        io.BytesIO(b"\x80\x02cdill._dill\n_load_type\nX" + len(name).to_bytes(4, "little") + name + b"\x85R.")
    ).load()
    assert load(b"dict") is dict
    with pytest.warns(BlockedGlobalWarning, match="FunctionType"):
        assert "Blocked_FunctionType" in repr(load(b"FunctionType"))
    with pytest.warns(BlockedGlobalWarning, match="CodeType"):
        assert "Blocked_" in repr(load(b"CodeType"))


# ---- layering: the library takes its base config as an argument -----------------------------------


def test_library_takes_base_config_as_argument(tmp_path):
    import ast
    import inspect
    from pathlib import Path

    import s2l_jax.pipeline.dp_import as dp_import

    modules = sorted(Path(dp_import.__file__).parent.glob("*.py"))
    assert len(modules) > 1  # the package's modules, not only its __init__
    trees = [ast.parse(m.read_text()) for m in modules]
    nodes = [n for tree in trees for n in ast.walk(tree)]
    imported = [a.name for n in nodes if isinstance(n, ast.Import) for a in n.names]
    imported += [n.module or "" for n in nodes if isinstance(n, ast.ImportFrom)]
    assert not [m for m in imported if m.split(".")[0] == "experiments"]
    assert inspect.signature(import_dp).parameters["base_config"].default is inspect.Parameter.empty
    with pytest.raises(ValueError, match="base_config"):
        import_dp(tmp_path / "never_read.ckpt", tmp_path / "out", None)


# ---- hydra interpolations, resolved only where read -------------------------------------------------


def test_cfg_reader_resolves_references_and_eval_arithmetic():
    from s2l_jax.pipeline.dp_import import DPConfig

    cfg = DPConfig(
        {
            "n_obs_steps": 2,
            "n_action_steps": 8,
            "n_latency_steps": 0,
            "obs_as_global_cond": True,
            "obs_as_local_cond": False,
            "task": {"obs_dim": 20, "action_dim": 2, "name": "pusht_lowdim"},
            "pad": "${eval:'${n_obs_steps}+${n_action_steps}-1'}",
            "mix": "${eval:'-(${n_action_steps} // 3) * 2 + 7 % 4 / 2'}",
            "global_cond_dim": "${eval: ${task.obs_dim}*${n_obs_steps} if ${obs_as_global_cond} else None}",
            "local_cond_dim": "${eval: ${task.obs_dim} if ${obs_as_local_cond} else None}",
            "input_dim": "${eval: ${task.action_dim} if ${obs_as_local_cond} or ${obs_as_global_cond} else 0}",
            "run_dir": "data/outputs/${now:%Y.%m.%d}/${task.name}",
            "policy": {
                "horizon": 16,
                "h": "${.horizon}",
                "To": "${..n_obs_steps}",
                "dims": ["${...pad}", "${..h}"],
            },
            "loop": "${loop}",
        }
    )
    assert cfg.get("pad") == 9 and cfg.get("mix") == -4 + 1.5
    assert (cfg.get("global_cond_dim"), cfg.get("local_cond_dim"), cfg.get("input_dim")) == (40, None, 2)
    assert (cfg.get("policy.h"), cfg.get("policy.To"), cfg.get("policy.dims")) == (16, 2, [9, 16])
    with pytest.raises(ValueError, match="resolver `now` is not supported"):
        cfg.get("run_dir")  # an unknown resolver fails only where it is read
    with pytest.raises(ValueError, match="refers back to itself"):
        cfg.get("loop")
    resolved = cfg.resolved()
    assert resolved["pad"] == 9 and resolved["run_dir"] == "data/outputs/${now:%Y.%m.%d}/${task.name}"


@pytest.mark.parametrize(
    "expr",
    [
        "__import__('os').system('true')",
        "2 ** 64",
        "(lambda: 1)()",
        "[1][0]",
        "x",
        "'a' + 'b'",
        "1 < 2",
        "().x",
    ],
)
def test_safe_arithmetic_rejects_everything_but_arithmetic(expr):
    from s2l_jax.pipeline.dp_import import safe_arithmetic

    with pytest.raises(ValueError, match="not plain arithmetic"):
        safe_arithmetic(expr)


def _dp_workspace_cfg(obs_dim=20, action_dim=2, down_dims=(16, 32)):
    """A DP low-dim workspace cfg as hydra leaves it in the checkpoint: interpolations unresolved."""
    return {
        "_target_": "diffusion_policy.workspace.train_diffusion_unet_lowdim_workspace.TrainDiffusionUnetLowdimWorkspace",
        "name": "train_diffusion_unet_lowdim",
        "task_name": "${task.name}",
        "obs_dim": "${task.obs_dim}",
        "action_dim": "${task.action_dim}",
        "horizon": 16,
        "n_obs_steps": 2,
        "n_action_steps": 8,
        "n_latency_steps": 0,
        "obs_as_local_cond": False,
        "obs_as_global_cond": True,
        "pred_action_steps_only": False,
        "task": {"name": "pusht_lowdim", "obs_dim": obs_dim, "action_dim": action_dim, "keypoint_dim": 2},
        "policy": {
            "_target_": LOWDIM,
            "model": {
                "_target_": "diffusion_policy.model.diffusion.conditional_unet1d.ConditionalUnet1D",
                "input_dim": "${eval: ${task.action_dim} if ${obs_as_local_cond} or ${obs_as_global_cond} else ${task.obs_dim} + ${task.action_dim}}",
                "local_cond_dim": "${eval: ${task.obs_dim} if ${obs_as_local_cond} else None}",
                "global_cond_dim": "${eval: ${task.obs_dim}*${n_obs_steps} if ${obs_as_global_cond} else None}",
                "diffusion_step_embed_dim": 64,
                "down_dims": list(down_dims),
                "kernel_size": 5,
                "n_groups": 8,
                "cond_predict_scale": True,
            },
            "noise_scheduler": dict(DP_DDPM_SCHEDULER),
            "horizon": "${horizon}",
            "obs_dim": "${obs_dim}",
            "action_dim": "${action_dim}",
            "n_action_steps": "${eval:'${n_action_steps}+${n_latency_steps}'}",
            "n_obs_steps": "${n_obs_steps}",
            "num_inference_steps": "${eval:'${n_action_steps} // 2'}",
            "obs_as_local_cond": "${obs_as_local_cond}",
            "obs_as_global_cond": "${obs_as_global_cond}",
            "pred_action_steps_only": "${pred_action_steps_only}",
            "oa_step_convention": True,
        },
        "dataloader": {"batch_size": 256},
        "training": {"seed": 42, "num_epochs": 5000},
        "logging": {
            "name": "${now:%Y.%m.%d-%H.%M.%S}_${name}_${task_name}",
            "tags": ["${name}", "${task_name}"],
        },
        "multi_run": {"run_dir": "data/outputs/${now:%Y.%m.%d}/${now:%H.%M.%S}_${name}_${task_name}"},
        "hydra": {"run": {"dir": "data/outputs/${now:%Y.%m.%d}/${now:%H.%M.%S}_${name}_${task_name}"}},
    }


def _save_dp_workspace_ckpt(path, global_step=1234, epoch=56, seed=0):
    """DP's BaseWorkspace.save_checkpoint layout: global_step, epoch and _output_dir as dill.dumps bytes."""
    torch.manual_seed(seed)
    cfg = omegaconf.OmegaConf.create(_dp_workspace_cfg())
    net = TorchUnet(2, 40, down_dims=(16, 32))
    sd = {f"model.{k}": v for k, v in net.state_dict().items()}
    for field, dim in (("obs", 20), ("action", 2)):
        sd[f"normalizer.params_dict.{field}.scale"] = torch.full((dim,), 2 / 512)
        sd[f"normalizer.params_dict.{field}.offset"] = torch.full((dim,), -1.0)
    pickles = {
        "_output_dir": dill.dumps(
            "data/outputs/2023.01.01/00.00.00_train_diffusion_unet_lowdim_pusht_lowdim"
        ),
        "global_step": dill.dumps(global_step),
        "epoch": dill.dumps(epoch),
    }
    payload = {"cfg": cfg, "state_dicts": {"model": sd, "ema_model": sd, "optimizer": {}}, "pickles": pickles}
    torch.save(payload, path, pickle_module=dill)
    return net


def test_dp_workspace_checkpoint_round_trips_step_and_settings(tmp_path):
    import warnings

    from s2l_jax.train.checkpoint import restore_policy

    _save_dp_workspace_ckpt(tmp_path / "epoch=0056.ckpt")
    with open(
        tmp_path / "epoch=0056.ckpt", "rb"
    ) as f:  # torch.save's protocol 2 wraps bytes in _codecs.encode
        assert b"_codecs" in f.read()
    with warnings.catch_warnings():
        warnings.simplefilter("error", BlockedGlobalWarning)  # nothing of a genuine DP file is blocked
        result = import_dp(tmp_path / "epoch=0056.ckpt", tmp_path / "imported", BASE)
    assert (result.global_step, result.epoch, result.task, result.weights) == (1234, 56, "pusht", "ema_model")
    assert "global_step 1234" in result.summary() and "epoch 56" in result.summary()
    restored = restore_policy(result, "latest")
    assert restored.restored == {"which": "latest", "step": 1234}
    s, config = restored.policy.spec, restored.config
    assert (s.horizon, s.n_obs_steps, s.n_action_steps, s.action_offset) == (16, 2, 8, 1)
    assert (s.num_inference_steps, s.num_train_steps, s.beta_schedule) == (4, 100, "squaredcos_cap_v2")
    assert tuple(config.model.down_dims) == (16, 32) and config.model.kernel_size == 5
    assert config.dp_source.global_step == 1234 and config.dp_source.epoch == 56
    assert config.train.num_steps == BASE.train.num_steps  # train fields come from the base config
    loaded = load_dp_checkpoint(tmp_path / "epoch=0056.ckpt")
    assert (
        loaded["cfg"]["policy"]["n_action_steps"] == 8
        and loaded["cfg"]["policy"]["model"]["local_cond_dim"] is None
    )
    assert loaded["cfg"]["hydra"]["run"]["dir"].startswith("data/outputs/${now:")  # kept as written


def test_cfg_is_read_without_omegaconf(tmp_path, monkeypatch):
    """With omegaconf not importable, the pickled DictConfig is read from its state and resolves the same."""
    import sys

    from s2l_jax.pipeline.dp_import import config_from_dp_cfg

    _save_dp_workspace_ckpt(tmp_path / "x.ckpt")
    with_omegaconf = load_dp_checkpoint(tmp_path / "x.ckpt")
    for name in [m for m in sys.modules if m == "omegaconf" or m.startswith("omegaconf.")]:
        monkeypatch.setitem(sys.modules, name, None)
    without = load_dp_checkpoint(tmp_path / "x.ckpt")
    assert without["cfg"] == with_omegaconf["cfg"] and without["cfg_unresolved"] == _dp_workspace_cfg()
    assert (without["global_step"], without["epoch"]) == (1234, 56)
    plain = config_from_dp_cfg(_dp_workspace_cfg(), BASE)  # a plain dict, never an omegaconf object
    assert (plain.policy.n_action_steps, plain.diffusion.num_inference_steps, plain.task) == (8, 4, "pusht")


def test_unreadable_step_is_reported_not_silent(tmp_path):
    from s2l_jax.pipeline.dp_import import training_progress

    assert training_progress({}) == (None, None)
    with pytest.warns(UserWarning, match="global_step"):
        assert training_progress({"global_step": b"\x80\x04not a pickle", "epoch": dill.dumps(3)}) == (
            None,
            3,
        )


# ---- DP's class defaults for fields a cfg leaves out -------------------------------------------------


def _minimal_cfg(**model):
    return {
        "task_name": "pusht_lowdim",
        "policy": {
            "_target_": LOWDIM,
            "model": {"cond_predict_scale": True, **model},
            "noise_scheduler": {"_target_": "diffusers.DDPMScheduler"},
            "horizon": 16,
            "obs_dim": 20,
            "action_dim": 2,
            "n_action_steps": 8,
            "n_obs_steps": 2,
            "obs_as_global_cond": True,
        },
    }


def test_missing_fields_take_dp_class_defaults(tmp_path):
    from s2l_jax.pipeline.dp_import import config_from_dp_cfg

    c = config_from_dp_cfg(_minimal_cfg(), BASE)
    assert tuple(c.model.down_dims) == (256, 512, 1024)
    assert (c.model.kernel_size, c.model.n_groups, c.model.diffusion_step_embed_dim) == (3, 8, 256)
    assert c.policy.action_offset == 2  # oa_step_convention False: DP executes action_pred[:, To : To + 8]
    assert (c.diffusion.num_train_steps, c.diffusion.num_inference_steps) == (1000, 1000)
    assert (c.diffusion.beta_schedule, c.diffusion.clip_sample) == ("linear", True)
    no_scale = _minimal_cfg()
    del no_scale["policy"]["model"]["cond_predict_scale"]
    with pytest.raises(ValueError, match="cond_predict_scale=False"):
        config_from_dp_cfg(no_scale, BASE)
    no_global = _minimal_cfg()
    del no_global["policy"]["obs_as_global_cond"]
    with pytest.raises(ValueError, match="obs_as_global_cond=False"):
        config_from_dp_cfg(no_global, BASE)
    # end to end: weights of a kernel-3 U-Net whose cfg names no kernel_size, executing from slot To
    save_dp_ckpt(tmp_path / "k3.ckpt", 20, 2, down_dims=(16, 32), kernel_size=None, oa_step_convention=None)
    policy, _, config = load_policy(import_dp(tmp_path / "k3.ckpt", tmp_path / "out", BASE))
    assert config.model.kernel_size == 3 and policy.spec.action_offset == 2


# ---- blocked globals are neutralised and reported -----------------------------------------------------


class _System:
    def __init__(self, cmd):
        self.cmd = cmd

    def __reduce__(self):
        import os

        return (os.system, (self.cmd,))


def test_blocked_globals_warn_and_run_nothing(tmp_path):
    import io

    marker = tmp_path / "ran"
    save_dp_ckpt(tmp_path / "x.ckpt", 20, 2, down_dims=(16, 32))
    ckpt = torch.load(tmp_path / "x.ckpt", weights_only=False)
    ckpt["pickles"] = {"payload": _System(f"touch {marker}")}
    torch.save(ckpt, tmp_path / "evil.ckpt", pickle_module=dill)
    with pytest.warns(BlockedGlobalWarning, match=r"`posix\.system`"):
        loaded = load_dp_checkpoint(tmp_path / "evil.ckpt")
    assert not marker.exists() and "blocked posix.system" in repr(loaded["pickles"]["payload"])
    for module, name in (("os", "system"), ("builtins", "eval"), ("__builtin__", "eval")):
        arg = f"touch {marker}" if name == "system" else f"open({str(marker)!r}, 'w')"
        raw = f"c{module}\n{name}\n(V{arg}\ntR.".encode()  # protocol 0: GLOBAL, MARK, str, TUPLE, REDUCE
        shown = "builtins" if module == "__builtin__" else module
        with pytest.warns(BlockedGlobalWarning, match=rf"`{shown}\.{name}`"):
            RestrictedUnpickler(io.BytesIO(raw)).load()
        assert not marker.exists()
