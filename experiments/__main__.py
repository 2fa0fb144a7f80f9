"""Entrypoint: `python -m experiments <command> --config experiments/configs/X.py:variant [--config.a.b=v]`.

Commands:
  pipeline       the S2L main job: demos → teacher → mode-seeking collection → student → evaluation
  collect_demos  scripted-expert demonstrations (Push-T, RoboMimic)
  train          a diffusion policy (teacher) on a dataset
  eval           a checkpoint (--checkpoint DIR) on the test seeds at the configured noise levels
  render         a GIF of an expert or policy episode
  sweep          student ablations on a finished pipeline run's rollouts (or on re-collected ones)
  figure         one of the paper's figures: pipeline runs, sweeps, figure.json and figure.png
  import_dp      a Diffusion Policy (PyTorch) checkpoint as one of ours
  results        rebuilds docs/results.md, the results page, from results/*/
Each one parses its config and calls into `s2l_jax`; a missing or malformed input (checkpoint, dataset,
config value) ends with a one-line error instead of a traceback (S2L_TRACEBACK=1 shows the traceback).
"""

import logging as py_logging
import os
import sys

from absl import app, flags, logging
from ml_collections import config_flags

from experiments import commands

if __name__ == "__main__":  # before the flags are defined: absl files them (and --help finds them) under it
    sys.argv[0] = "python -m experiments"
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
    usage = f"usage: python -m experiments <{'|'.join(commands.COMMANDS)}> --config FILE:VARIANT"
    if len(argv) != 2:
        raise SystemExit(f"error: expected one command, got {argv[1:] or 'none'}\n{usage}")
    if argv[1] not in commands.COMMANDS:
        raise SystemExit(f"error: unknown command {argv[1]!r}\n{usage}")
    # a failed orbax restore leaves reads running in threads that then report "Event loop is closed", or
    # whose failures asyncio logs as never retrieved when their tasks are collected
    sys.unraisablehook = _quiet_abandoned_io(sys.unraisablehook)
    py_logging.getLogger("asyncio").addFilter(abandoned_read_filter)
    logging.set_verbosity(logging.WARNING)  # keep orbax's per-checkpoint INFO lines out of the progress bars
    from s2l_jax.parallel import initialize_from_env

    initialize_from_env()  # multi-host jobs only (docs/multi_gpu.md); a no-op for a single process
    if FLAGS.config is not None:
        try:
            FLAGS.config.get("task")  # config_flags defers a config file's load error to first use
        except OSError as e:
            where = [
                line.strip() for line in str(e).splitlines() if "No such file" in line or "Errno" in line
            ]
            raise SystemExit(f"error: cannot load --config: {where[-1] if where else e}") from None
    try:
        # the --config.a.b=v values given on the command line, flat ({"a.b": v}); `eval` applies only these
        cli = config_flags.get_override_values(FLAGS["config"]) if FLAGS.config is not None else {}
        commands.COMMANDS[argv[1]](FLAGS.config, FLAGS.checkpoint, FLAGS.out, cli)
    except (FileNotFoundError, ValueError) as e:  # missing or malformed input (StoreError is a ValueError)
        if os.environ.get("S2L_TRACEBACK"):
            raise
        raise SystemExit(f"error: {e}") from None  # S2L_TRACEBACK=1: the traceback instead
    except (FileExistsError, NotADirectoryError, IsADirectoryError, PermissionError) as e:
        if os.environ.get("S2L_TRACEBACK"):
            raise
        raise SystemExit(f"error: cannot write {e.filename}: {e.strerror}") from None
    except KeyboardInterrupt:
        # stores and checkpoints are written atomically, so what was finished is kept
        print(
            "\ninterrupted: finished stages, episodes and checkpoints are kept; the same command resumes",
            file=sys.stderr,
        )
        raise SystemExit(130) from None


def _quiet_abandoned_io(hook):
    """An unraisable-exception hook without the "Event loop is closed" errors that a failed orbax restore's
    remaining reads raise in their threads while the command gives up (and prints its one-line error)."""

    def quiet(u) -> None:
        if not (isinstance(u.exc_value, RuntimeError) and str(u.exc_value) == "Event loop is closed"):
            hook(u)

    return quiet


def abandoned_read_filter(record: py_logging.LogRecord) -> bool:
    """False for asyncio's "Task/Future exception was never retrieved" report of a TensorStore read (the
    ones a failed orbax restore abandons, after the restore's own error was raised); True otherwise."""
    exc = record.exc_info[1] if record.exc_info else None
    unretrieved = str(record.msg).startswith(("Task exception was never", "Future exception was never"))
    return not (unretrieved and exc is not None and "tensorstore_spec" in str(exc))


def parse_flags(argv: list[str]) -> list[str]:
    """absl's flag parsing, with a bad --config (file, variant, field, value) as one error line."""
    given = [a.split("=")[0] for a in argv[1:]]
    if "--config" not in given and (overrides := [a for a in given if a.startswith("--config.")]):
        raise SystemExit(
            f"error: {overrides[0]} overrides a field of a --config file, and none was given; add one, "
            "e.g. --config experiments/configs/pusht_teacher.py:cpu (for eval: only its eval/env fields apply)"
        )
    try:
        return FLAGS(argv)
    except flags.Error as e:  # config_flags embeds the config file's traceback in its message
        lines = [line for line in str(e).splitlines() if line.strip()]
        head, last = lines[0].rstrip(":"), lines[-1].strip()
        raise SystemExit(f"error: {head}" + (f": {last}" if last != lines[0] else "")) from None
    except (AttributeError, KeyError) as e:  # ml_collections: an override names a field the config lacks
        name = str(e).strip("\"'")  # (KeyError when a middle part of the dotted name is missing)
        bad = [
            a.split("=")[0] for a in argv if a.startswith("--config.") and name in a.split("=")[0].split(".")
        ]
        raise SystemExit(
            f"error: the config has no field {name!r} (in {', '.join(bad) or 'an override'})"
        ) from None


if __name__ == "__main__":
    app.run(main, flags_parser=parse_flags)
