"""Keep a long job's terminal for its progress and results; the libraries' chatter goes to a log file."""

from __future__ import annotations

import logging
import os
import sys
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def divert_to_log(path: Path) -> Iterator[Path]:
    """Send what is written to file descriptors 1 and 2, sys.stderr, warnings and logging records to `path`.

    Native libraries (the SVT-AV1 video encoder under PyAV, MuJoCo, EGL) write to the descriptors
    directly, and child processes inherit them, so the redirection is at the descriptor level. Only
    Python's sys.stdout moves, to a copy of the terminal's descriptor: the job's own console and
    progress display keep drawing there. sys.stderr stays on descriptor 2, because libraries bind it
    when they set up their loggers (robosuite's, at import)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    log = open(path, "a", buffering=1, encoding="utf-8", errors="replace")
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    stdout = sys.stdout
    terminal = open(os.dup(saved[1]), "w", buffering=1, encoding=stdout.encoding, errors="replace")
    handler = logging.StreamHandler(log)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    showwarning = warnings.showwarning

    def to_log(message, category, filename, lineno, file=None, line=None):
        log.write(warnings.formatwarning(message, category, filename, lineno, line))

    try:
        for fd in (1, 2):
            os.dup2(log.fileno(), fd)
        sys.stdout = terminal
        warnings.showwarning = to_log
        logging.getLogger().addHandler(handler)
        yield path
    finally:
        logging.getLogger().removeHandler(handler)
        warnings.showwarning = showwarning
        terminal.flush()
        sys.stderr.flush()
        sys.stdout = stdout
        for fd in (1, 2):
            os.dup2(saved[fd], fd)
            os.close(saved[fd])
        terminal.close()
        log.close()
