"""Entrypoint: `python -m experiments <command> --config experiments/configs/X.py:variant [--config.a.b=v]`.

Commands: pipeline (the S2L main job), collect_demos, train, eval, render. Each one parses its config and calls into `s2l_jax`.
"""

import sys

from absl import app, flags, logging
from ml_collections import config_flags

from experiments import commands

config_flags.DEFINE_config_file(
    "config", None, "Config file and variant, e.g. experiments/configs/pusht.py:default"
)
flags.DEFINE_string(
    "checkpoint",
    None,
    "eval/render: checkpoint folder written by `train` (its ckpt/ folder); import_dp: a DP epoch=XXXX.ckpt file",
)
flags.DEFINE_string("out", None, "where to write outputs (defaults depend on the command)")
FLAGS = flags.FLAGS


def main(argv: list[str]) -> None:
    if len(argv) != 2 or argv[1] not in commands.COMMANDS:
        raise app.UsageError(
            f"usage: python -m experiments <{'|'.join(commands.COMMANDS)}> --config FILE:VARIANT"
        )
    logging.set_verbosity(logging.WARNING)  # keep orbax's per-checkpoint INFO lines out of the progress bars
    from s2l_jax.parallel import initialize_from_env

    initialize_from_env()  # multi-host jobs only (docs/multi_gpu.md); a no-op for a single process
    commands.COMMANDS[argv[1]](FLAGS.config, FLAGS.checkpoint, FLAGS.out)


if __name__ == "__main__":
    sys.argv[0] = "python -m experiments"
    app.run(main)
