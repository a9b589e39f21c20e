"""Write files whole or not at all: a crash never leaves a half-written output behind."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from .errors import UserError


def cache_root() -> Path:
    """smva's cache: `$SMVA_CACHE`, else ~/.cache/smva (backbones, the tiny dataset, simulator verdicts)."""
    env = os.environ.get("SMVA_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "smva"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "", *, replace: bool = True) -> Iterator[Path]:
    """A temporary path beside `path` that replaces it only if the block succeeds.

    `replace=False` never overwrites: the file appears at `path` only if none was made there meanwhile."""
    path = Path(path)
    if not path.parent.is_dir():
        raise UserError(f"cannot write {path}: directory {path.parent} does not exist")
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix or path.suffix)
    os.close(fd)
    # mkstemp makes the file private (0600); outputs are meant to be shared, so use the umask like open() does.
    os.chmod(tmp, 0o666 & ~_umask())
    try:
        yield Path(tmp)
        if replace:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)  # unlike a rename, fails if `path` exists
            except FileExistsError:
                raise UserError(f"{path} was created by another process meanwhile: nothing written") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


@contextmanager
def atomic_text(path: str | os.PathLike) -> Iterator:
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="") as f:
        yield f


def save_figure(fig, path: str | os.PathLike, dpi: int) -> Path:
    """A matplotlib Figure as a PNG at `path`, written whole (atomically); returns the path."""
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    return path
