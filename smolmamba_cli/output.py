"""Keep the terminal for smva's own output: the libraries' chatter goes to a log file."""

from __future__ import annotations

import logging
import os
import sys
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

# Loggers that say nothing a user of smva can act on: robosuite warns on import that it has no private
# macro file (three lines, twice with a root handler), torch.utils.cpp_extension that no CUDA runtime is
# found when a CUDA toolkit is installed on a machine without a GPU.
CHATTER = ("robosuite_logs", "torch.utils.cpp_extension")
_diverting = False  # divert_to_log is active: its log takes everything, the chatter included


class _ToLog(logging.Filter):
    """A logger filter that writes each record to a file, opened at the first record, and lets none through."""

    def __init__(self, path: Path):
        super().__init__()
        self.path, self.file = path, None
        self.formatter = logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")

    def filter(self, record: logging.LogRecord) -> bool:
        if _diverting:
            return True
        if self.file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.file = open(self.path, "a", buffering=1, encoding="utf-8", errors="replace")
        self.file.write(self.formatter.format(record) + "\n")
        return False


def chatter_to_log(path: Path, loggers: tuple[str, ...] = CHATTER) -> None:
    """From now on, for this process, write what `loggers` log to `path` instead of the terminal.

    A filter on the logger itself, set before the library is imported, stops a record ahead of every
    handler, both the ones the library adds to its logger and the root's; nothing is written (nor
    imported) unless a record comes."""
    for name in loggers:
        logging.getLogger(name).addFilter(_ToLog(path))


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

    global _diverting
    try:
        _diverting = True
        for fd in (1, 2):
            os.dup2(log.fileno(), fd)
        sys.stdout = terminal
        warnings.showwarning = to_log
        logging.getLogger().addHandler(handler)
        yield path
    finally:
        _diverting = False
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
