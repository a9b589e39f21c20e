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
    """Send what is written to file descriptors 1 and 2, Python warnings and logging records to `path`.

    Native libraries (the SVT-AV1 video encoder under PyAV, MuJoCo, EGL) write to the descriptors
    directly, and child processes inherit them, so the redirection is at the descriptor level. Python's
    sys.stdout and sys.stderr move to copies of the terminal's descriptors: rich consoles and progress
    bars keep drawing there."""
    path.parent.mkdir(parents=True, exist_ok=True)
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    log = open(path, "a", buffering=1, encoding="utf-8", errors="replace")
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    streams = sys.stdout, sys.stderr
    terminal = [open(os.dup(saved[fd]), "w", buffering=1, encoding=s.encoding, errors="replace")
                for fd, s in zip((1, 2), streams)]
    handler = logging.StreamHandler(log)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    showwarning = warnings.showwarning

    def to_log(message, category, filename, lineno, file=None, line=None):
        log.write(warnings.formatwarning(message, category, filename, lineno, line))

    try:
        for fd in (1, 2):
            os.dup2(log.fileno(), fd)
        sys.stdout, sys.stderr = terminal
        warnings.showwarning = to_log
        logging.getLogger().addHandler(handler)
        yield path
    finally:
        logging.getLogger().removeHandler(handler)
        warnings.showwarning = showwarning
        for stream in terminal:
            stream.flush()
        sys.stdout, sys.stderr = streams
        for fd in (1, 2):
            os.dup2(saved[fd], fd)
            os.close(saved[fd])
        for stream in terminal:
            stream.close()
        log.close()
