"""divert_to_log: native writes, child processes, stderr, warnings and logging go to the log; stdout stays."""

import logging
import os
import subprocess
import sys
import warnings

from smolmamba_cli.output import divert_to_log

# Run as its own process, so that sys.stdout and sys.stderr are the plain streams on descriptors 1 and 2.
JOB = """
import logging, os, subprocess, sys, warnings
from pathlib import Path
from smolmamba_cli.output import divert_to_log

with divert_to_log(Path(sys.argv[1])):
    os.write(1, b"native stdout\\n")
    os.write(2, b"native stderr\\n")
    subprocess.run([sys.executable, "-c", "import sys; print('child out'); print('child err', file=sys.stderr)"])
    warnings.warn("a deprecation", DeprecationWarning, stacklevel=1)
    logging.getLogger("some.library").warning("a library's warning")
    logging.getLogger("chatty").addHandler(logging.StreamHandler(sys.stderr))  # set up during the job
    logging.getLogger("chatty").warning("chatty's own handler")
    print("a library's note", file=sys.stderr)
    print("progress for the user")
print("after")
print("stderr after", file=sys.stderr)
"""


def test_descriptors_children_stderr_warnings_and_logging_go_to_the_log(tmp_path):
    log = tmp_path / "sub" / "job.log"
    r = subprocess.run([sys.executable, "-c", JOB, str(log)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert (r.stdout, r.stderr) == ("progress for the user\nafter\n", "stderr after\n")
    text = log.read_text()
    for line in (
        "native stdout",
        "native stderr",
        "child out",
        "child err",
        "a deprecation",
        "some.library: a library's warning",
        "chatty's own handler",
        "a library's note",
    ):
        assert line in text
    assert "progress for the user" not in text


def test_everything_is_restored_after_an_error(tmp_path, capfd):
    streams, showwarning, handlers = (sys.stdout, sys.stderr), warnings.showwarning, list(logging.getLogger().handlers)
    try:
        with divert_to_log(tmp_path / "job.log"):
            raise KeyError("boom")
    except KeyError:
        pass
    assert (sys.stdout, sys.stderr) == streams and warnings.showwarning is showwarning
    assert logging.getLogger().handlers == handlers
    os.write(1, b"back on the terminal\n")
    assert capfd.readouterr().out == "back on the terminal\n"
