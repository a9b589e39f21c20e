"""Whether a process still runs, for the tests that kill a sweep and look for its workers."""

from pathlib import Path


def alive(pid: int) -> bool:
    """True while `pid` exists and is not a zombie (an exited child its dead parent left unreaped)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False
