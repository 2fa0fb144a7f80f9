"""`eval`'s overrides: a config contributes only its command-line values (eval.py also its env backend)."""

from absl import flags
from ml_collections import config_flags

from experiments.commands import eval_overrides


def _parse(*args: str):
    argv = ["prog", *args]  # as `python -m experiments eval ...` would see them
    fv = flags.FlagValues()
    config_flags.DEFINE_config_file("config", None, "config", flag_values=fv, sys_argv=argv)
    fv(argv)
    return fv.config, config_flags.get_override_values(fv["config"])


def test_experiment_config_contributes_only_command_line_values():
    config, cli = _parse(
        "--config=experiments/configs/pusht_teacher.py:cpu",
        "--config.eval.num_episodes=50",
        "--config.eval.noise_levels=(0.0,)",
    )
    assert cli == {"eval.num_episodes": 50, "eval.noise_levels": (0.0,)}
    # the file's noise_kind ("bid"), seed range, validation fields, ... are not applied to the checkpoint
    assert eval_overrides(config, cli) == {"eval": {"num_episodes": 50, "noise_levels": (0.0,)}}


def test_experiment_config_without_overrides_keeps_the_checkpoint_settings():
    config, cli = _parse("--config=experiments/configs/lift_s2l.py:smoke")
    assert cli == {} and eval_overrides(config, cli) == {}


def test_fields_outside_eval_and_env_are_ignored(capsys):
    config, cli = _parse(
        "--config=experiments/configs/pusht_teacher.py:cpu",
        "--config.train.lr=0.5",
        "--config.env.backend=mjx",
    )
    assert eval_overrides(config, cli) == {"env": {"backend": "mjx"}}
    assert "ignoring --config.{train}.*" in capsys.readouterr().out


def test_eval_config_contributes_its_backend_and_the_command_line_values():
    config, cli = _parse("--config=experiments/configs/eval.py:mjx")
    assert eval_overrides(config, cli) == {"env": {"backend": "mjx"}}
    config, cli = _parse("--config=experiments/configs/eval.py", "--config.env.backend=mjx")
    assert eval_overrides(config, cli) == {"env": {"backend": "mjx"}}
    # every eval option can be set on it, and only those given replace the checkpoint's
    config, cli = _parse(
        "--config=experiments/configs/eval.py:mjx",
        "--config.env.physics=fast",
        "--config.eval.num_episodes=20",
        "--config.eval.seed_start=200000",
        "--config.eval.max_envs=25",
        "--config.eval.rule.num_candidates=8",
        "--config.eval.rule.mode_coef=-0.5",
        "--config.eval.sampler.method=ddim",
    )
    assert eval_overrides(config, cli) == {
        "env": {"backend": "mjx", "physics": "fast"},
        "eval": {
            "num_episodes": 20,
            "seed_start": 200000,
            "max_envs": 25,
            "rule": {"num_candidates": 8, "mode_coef": -0.5},
            "sampler": {"method": "ddim"},
        },
    }
    config, cli = _parse("--config=experiments/configs/eval.py")
    assert eval_overrides(config, cli) == {"env": {"backend": "pymunk"}}
    assert eval_overrides(None, {}) == {}
