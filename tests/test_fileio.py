import os
import stat

import pytest

from smolmamba_cli.errors import UserError
from smolmamba_cli.fileio import atomic_text


def test_atomic_text_writes_whole_files_with_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        with atomic_text(tmp_path / "out.txt") as f:
            f.write("hello\n")
    finally:
        os.umask(old)
    out = tmp_path / "out.txt"
    assert out.read_text() == "hello\n"
    assert stat.S_IMODE(out.stat().st_mode) == 0o644  # shareable, like open() would make it
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_atomic_text_leaves_nothing_when_the_block_fails(tmp_path):
    (tmp_path / "out.txt").write_text("old\n")
    with pytest.raises(RuntimeError), atomic_text(tmp_path / "out.txt") as f:
        f.write("half")
        raise RuntimeError("crash")
    assert (tmp_path / "out.txt").read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_atomic_text_needs_an_existing_directory(tmp_path):
    with pytest.raises(UserError, match="directory .* does not exist"), atomic_text(tmp_path / "no" / "out.txt"):
        pass
