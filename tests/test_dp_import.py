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
from s2l_jax.train.checkpoint import load_policy  # noqa: E402
from s2l_jax.train.dp_import import RestrictedUnpickler, import_dp, load_dp_checkpoint  # noqa: E402

LOWDIM = "diffusion_policy.policy.diffusion_unet_lowdim_policy.DiffusionUnetLowdimPolicy"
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


def make_cfg(obs_dim, action_dim, n_obs=2, horizon=16, n_act=8, down_dims=SMALL, target=LOWDIM, **policy_kw):
    cfg = {
        "_target_": "diffusion_policy.workspace.train_diffusion_unet_lowdim_workspace.TrainDiffusionUnetLowdimWorkspace",
        "task_name": "pusht_lowdim",
        "obs_dim": obs_dim,
        "action_dim": action_dim,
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
                "kernel_size": 5,
                "n_groups": 8,
                "cond_predict_scale": True,
            },
            "noise_scheduler": {
                "_target_": "diffusers.schedulers.scheduling_ddpm.DDPMScheduler",
                "num_train_timesteps": 100,
                "beta_start": 0.0001,
                "beta_end": 0.02,
                "beta_schedule": "squaredcos_cap_v2",
                "variance_type": "fixed_small",
                "clip_sample": True,
                "prediction_type": "epsilon",
            },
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
    return omegaconf.OmegaConf.create(cfg)


def save_dp_ckpt(path, obs_dim, action_dim, n_obs=2, seed=0, state_dicts=None, **cfg_kw):
    torch.manual_seed(seed)
    down_dims = cfg_kw.get("down_dims", SMALL)
    net = TorchUnet(action_dim, obs_dim * n_obs, down_dims=down_dims)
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
        "pickles": {},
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
    "square_abs": dict(obs_dim=23, action_dim=10, n_obs=2),
}


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    out = {}
    for name, lay in LAYOUTS.items():
        d = tmp_path_factory.mktemp(name)
        net = save_dp_ckpt(d / "epoch=0100.ckpt", **lay)
        ckpt_dir = import_dp(d / "epoch=0100.ckpt", d / "imported")
        out[name] = (net.eval(), ckpt_dir, lay)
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
    from s2l_jax.eval.run import evaluate_policy

    save_dp_ckpt(
        tmp_path / "a.ckpt", 20, 2, n_obs=3, horizon=16, n_act=6, down_dims=(16, 32), num_inference_steps=4
    )
    policy, params, config = load_policy(import_dp(tmp_path / "a.ckpt", tmp_path / "imp"))
    s = policy.spec
    assert (s.horizon, s.n_obs_steps, s.n_action_steps, s.action_offset) == (16, 3, 6, 2)
    assert (s.num_inference_steps, s.num_train_steps, s.sampler) == (4, 100, "ddpm")
    assert config.task == "pusht" and tuple(config.model.down_dims) == (16, 32)
    report = evaluate_policy(policy, params, "pusht", 2, NoiseConfig())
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
        import_dp(tmp_path / "x.ckpt", tmp_path / "out")


def test_missing_state_dicts(tmp_path):
    save_dp_ckpt(tmp_path / "x.ckpt", 20, 2, down_dims=(16, 32), state_dicts=lambda sd: {"optimizer": {}})
    with pytest.raises(ValueError, match=r"neither state_dicts\.ema_model nor state_dicts\.model"):
        import_dp(tmp_path / "x.ckpt", tmp_path / "out")


def test_falls_back_to_model_weights(tmp_path):
    save_dp_ckpt(tmp_path / "x.ckpt", 20, 2, down_dims=(16, 32), state_dicts=lambda sd: {"model": sd})
    assert (import_dp(tmp_path / "x.ckpt", tmp_path / "out") / "policy.json").exists()


def test_missing_and_mismatched_weights(tmp_path):
    def drop(sd):
        sd = dict(sd)
        del sd["model.mid_modules.0.cond_encoder.1.weight"]
        return {"ema_model": sd}

    save_dp_ckpt(tmp_path / "x.ckpt", 20, 2, down_dims=(16, 32), state_dicts=drop)
    with pytest.raises(ValueError, match=r"missing `model\.mid_modules\.0\.cond_encoder\.1\.weight`"):
        import_dp(tmp_path / "x.ckpt", tmp_path / "out")

    def bad_shape(sd):
        sd = dict(sd)
        sd["model.down_modules.0.0.blocks.0.block.0.weight"] = torch.zeros(16, 2, 3)
        return {"ema_model": sd}

    save_dp_ckpt(tmp_path / "y.ckpt", 20, 2, down_dims=(16, 32), state_dicts=bad_shape)
    with pytest.raises(
        ValueError, match=r"down_modules\.0\.0\.blocks\.0\.block\.0\.weight` has shape \(16, 2, 3\)"
    ):
        import_dp(tmp_path / "y.ckpt", tmp_path / "out2")


def test_obs_as_global_cond_false_and_missing_normalizer(tmp_path):
    save_dp_ckpt(tmp_path / "x.ckpt", 20, 2, down_dims=(16, 32), obs_as_global_cond=False)
    with pytest.raises(ValueError, match="obs_as_global_cond"):
        import_dp(tmp_path / "x.ckpt", tmp_path / "out")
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
        import_dp(tmp_path / "y.ckpt", tmp_path / "out2")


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
    loaded = load_dp_checkpoint(tmp_path / "evil.ckpt")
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
    assert "Blocked_FunctionType" in repr(load(b"FunctionType")) and "Blocked_" in repr(load(b"CodeType"))
