"""The first compile of a model's kernels, shown as two lines on standard error.

:mod:`anytime_mcts._kernels` announces a compile on the logger ``anytime_mcts.compile``;
:func:`show_compiles` prints it (the command line and every worker process call it), so
that a wait of seconds is said, with its length, instead of passing in silence.
"""

from __future__ import annotations

import contextlib
import logging
import sys
from typing import TextIO

_LOGGER = "anytime_mcts.compile"


class _CompileLines(logging.Handler):
    """``anytime-mcts: compiling the search for Pendulum-v1, once per machine ...``, then
    ``anytime-mcts: compiled the search for Pendulum-v1: 12.3 s``."""

    def __init__(self, stream: TextIO | None) -> None:
        super().__init__(logging.INFO)
        self._stream = stream
        self._started: dict[str, float] = {}  # what -> the start record's time

    def emit(self, record: logging.LogRecord) -> None:
        what = str(record.args[0]) if isinstance(record.args, tuple) and record.args else ""
        phase = getattr(record, "compile", "")
        if phase == "start":
            self._started[what] = record.created
            line = f"{record.getMessage()} ..."
        else:
            took = record.created - self._started.pop(what, record.created)
            line = f"{record.getMessage()}: {took:.1f} s"
        stream = self._stream or sys.stderr
        # A closed terminal: the line is not worth a failure.
        with contextlib.suppress(OSError, ValueError):
            print(f"anytime-mcts: {line}", file=stream, flush=True)


def show_compiles(stream: TextIO | None = None) -> None:
    """Print first compiles of models' kernels on ``stream`` (standard error) from now on,
    once per process however often this is called."""
    logger = logging.getLogger(_LOGGER)
    if not any(isinstance(h, _CompileLines) for h in logger.handlers):
        logger.addHandler(_CompileLines(stream))
    logger.setLevel(logging.INFO)
    logger.propagate = False
