"""Drake's log, quieted for one call: pydrake sends its C++ spdlog lines to Python's "drake"
logger and keeps the C++ level in step with that logger's, so its level is the one switch."""

from __future__ import annotations

import contextlib
import logging


@contextlib.contextmanager
def drake_log_level(level: int):
    """Within the block, Drake logs only at `level` and above (never more than outside it);
    the previous level comes back on exit, an exception included."""
    logger = logging.getLogger("drake")
    previous = logger.level
    logger.setLevel(max(previous, level))
    try:
        yield
    finally:
        logger.setLevel(previous)
