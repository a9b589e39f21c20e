"""divert_to_log: native writes, child processes, warnings and logging go to the log; Python's streams stay."""

import logging
import os
import subprocess
import sys
import warnings

from smolmamba_cli.output import divert_to_log


def test_descriptors_children_warnings_and_logging_go_to_the_log(tmp_path, capfd):
    log = tmp_path / "sub" / "job.log"
    with divert_to_log(log):
        os.write(1, b"native stdout\n")
        os.write(2, b"native stderr\n")
        subprocess.run([sys.executable, "-c", "import sys; print('child out'); print('child err', file=sys.stderr)"],
                       check=True)
        warnings.warn("a deprecation", DeprecationWarning, stacklevel=1)
        logging.getLogger("some.library").warning("a library's warning")
        print("progress for the user")
        print("an error for the user", file=sys.stderr)
    print("after")
    out, err = capfd.readouterr()
    assert out == "progress for the user\nafter\n" and err == "an error for the user\n"
    text = log.read_text()
    for line in ("native stdout", "native stderr", "child out", "child err", "a deprecation",
                 "some.library: a library's warning"):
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
