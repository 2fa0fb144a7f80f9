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
config value), a folder in use, a missing optional package or an environment fault (a full disk) ends
with a one-line error instead of a traceback (--debug or S2L_TRACEBACK=1 shows the traceback), and a
warning is one `warning:` line. `train --new_run` starts a new run in a folder that holds another one.
"""

import errno
import logging as py_logging
import os
import re
import sys
import warnings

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
flags.DEFINE_bool(
    "new_run",
    False,
    "train: start a new run (a new id) in an --out that holds one trained otherwise, moving that one to "
    "<out>/replaced/<its id> (without it, such a folder is refused)",
)
flags.DEFINE_bool(
    "debug", False, "show the traceback of an error instead of its one line (as S2L_TRACEBACK=1)"
)
FLAGS = flags.FLAGS

# the optional packages a command may need, and the extra that installs them
EXTRAS = {
    "torch": "import",
    "dill": "import",
    "omegaconf": "import",
    "tensorboardX": "loggers",
    "wandb": "loggers",
}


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
    warnings.showwarning = _one_line_warnings
    logging.set_verbosity(logging.WARNING)  # keep orbax's per-checkpoint INFO lines out of the progress bars
    from s2l_jax.parallel import initialize_from_env, use_cpu_cores

    use_cpu_cores()  # on the CPU, batches split over the cores (s2l_jax/parallel/host.py)
    initialize_from_env()  # multi-host jobs only (docs/multi_gpu.md); a no-op for a single process
    if FLAGS.config is not None:
        try:
            FLAGS.config.get("task")  # config_flags defers a config file's load error to first use
        except OSError as e:
            where = [
                line.strip() for line in str(e).splitlines() if "No such file" in line or "Errno" in line
            ]
            raise SystemExit(f"error: cannot load --config: {where[-1] if where else e}") from None
    kwargs = {}
    if FLAGS.new_run:
        if argv[1] != "train":
            raise SystemExit(f"error: --new_run applies to `train` only, not `{argv[1]}`")
        kwargs["new_run"] = True
    try:
        # the --config.a.b=v values given on the command line, flat ({"a.b": v}); `eval` applies only these
        cli = config_flags.get_override_values(FLAGS["config"]) if FLAGS.config is not None else {}
        commands.COMMANDS[argv[1]](FLAGS.config, FLAGS.checkpoint, FLAGS.out, cli, **kwargs)
    except KeyboardInterrupt:
        # stores and checkpoints are written atomically, so what was finished is kept
        print(
            "\ninterrupted: finished stages, episodes and checkpoints are kept; the same command resumes",
            file=sys.stderr,
        )
        raise SystemExit(130) from None
    except Exception as e:
        line = error_line(e, argv[1])
        if line is None or FLAGS.debug or os.environ.get("S2L_TRACEBACK"):
            raise
        raise SystemExit(line) from None


def error_line(e: BaseException, command: str = "") -> str | None:
    """The one `error:` line for a user error or an environment fault (None for anything else, a bug,
    whose traceback is kept): missing or malformed input, a folder in use, a missing optional package,
    a folder that cannot be written, a full disk."""
    from s2l_jax.io.lock import LockHeld

    if isinstance(e, ModuleNotFoundError) and e.name:
        top = e.name.split(".")[0]
        extra = EXTRAS.get(top)
        if extra is None:
            return None
        return (
            f"error: `{command}` needs the optional package {top}, which is not installed: "
            f"pip install -e '.[{extra}]'"
        )
    if isinstance(e, LockHeld | FileNotFoundError | ValueError):  # StoreError is a ValueError
        return f"error: {_first_line(e)}"
    if isinstance(e, FileExistsError | NotADirectoryError | IsADirectoryError | PermissionError):
        return f"error: cannot write {e.filename}: {e.strerror}"
    fault = _os_fault(e)
    if fault is not None:
        where = f" ({fault.filename})" if fault.filename else ""
        hint = (
            ": free some space, then run the same command again (finished work is kept)"
            if fault.errno == errno.ENOSPC
            else ""
        )
        return f"error: {fault.strerror or fault}{where}{hint}"
    return None


def _os_fault(e: BaseException) -> OSError | None:
    """The OSError with an errno in `e` or the exceptions it was raised from (zarr and orbax wrap them)."""
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno is not None:
            return e
        e = e.__cause__ or e.__context__
    return None


def _first_line(e: BaseException) -> str:
    text = str(e) if not isinstance(e, KeyError) else str(e.args[0] if e.args else e)
    return " ".join(text.split("\n")).strip()


def _one_line_warnings(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as one `warning:` line each, without the source line Python prints by default."""
    print(f"warning: {message}", file=file or sys.stderr)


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
        name, hint = _missing_field(e)  # (KeyError when a middle part of the dotted name is missing)
        bad = [
            a.split("=")[0] for a in argv if a.startswith("--config.") and name in a.split("=")[0].split(".")
        ]
        raise SystemExit(
            f"error: the config has no field {name!r} (in {', '.join(bad) or 'an override'})"
            + (f"; did you mean {hint!r}?" if hint else "")
        ) from None


def _missing_field(e: BaseException) -> tuple[str, str]:
    """(the field name, ml_collections' suggestion or "") of the error an override of a missing field
    raises: an AttributeError holding a KeyError whose message is "'name'" and, maybe, a line
    'Did you mean "other" instead of "name"?'."""
    inner = e.args[0] if e.args else e
    while isinstance(inner, BaseException) and inner.args:
        inner = inner.args[0]
    lines = str(inner).splitlines() or [""]
    name = lines[0].strip().strip("\"'")
    hint = ""
    for line in lines[1:]:
        m = re.search(r'Did you mean "([^"]+)"', line)
        if m:
            hint = m.group(1)
    return name, hint


if __name__ == "__main__":
    app.run(main, flags_parser=parse_flags)
