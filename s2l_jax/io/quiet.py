"""robosuite without its start-up warnings: importing it logs several (no private macro file, optional
robot models and IK solvers missing) that say nothing about the tasks here, once per worker process."""

from __future__ import annotations

import logging
from types import ModuleType

_LOGGER = "robosuite_logs"


def _errors_only(record: logging.LogRecord) -> bool:
    return record.levelno >= logging.ERROR


def import_robosuite() -> ModuleType:
    """`import robosuite` with its loggers showing errors only; the filter is installed before the
    import, since robosuite logs while it imports."""
    logger = logging.getLogger(_LOGGER)
    if _errors_only not in logger.filters:
        logger.addFilter(_errors_only)
    import robosuite

    for name in list(logging.root.manager.loggerDict):
        if name.startswith("robosuite"):
            logging.getLogger(name).setLevel(logging.ERROR)
    return robosuite
