"""Every command and every option of `smva` is in README.md, in a section that shows the command."""

import re
from pathlib import Path

import pytest
import typer.main

from smolmamba_cli.cli import app

README = (Path(__file__).resolve().parent.parent / "README.md").read_text()
# Options every command has, documented once for all (README's "Commands" introduction).
COMMON = {"--help", "--db"}


def _commands(group, path: tuple[str, ...] = ()):
    for name, command in sorted(group.commands.items()):
        if hasattr(command, "commands"):  # a group (typer's click objects are its own, not click's classes)
            yield from _commands(command, (*path, name))
        else:
            yield (*path, name), command


COMMANDS = dict(_commands(typer.main.get_command(app)))


def _sections(path: tuple[str, ...]) -> list[str]:
    """README's sections (split at headings) that show `smva PATH` followed by a space, `]` or line end."""
    pattern = re.compile(r"smva " + re.escape(" ".join(path)) + r"(?=[\s\]`|]|$)", re.M)
    return [s for s in re.split(r"^#+ ", README, flags=re.M) if pattern.search(s)]


@pytest.mark.parametrize("path", sorted(COMMANDS), ids=" ".join)
def test_command_and_its_options_are_in_the_readme(path):
    sections = _sections(path)
    assert sections, f"README.md never shows `smva {' '.join(path)}`"
    text = "\n".join(sections)
    missing = [
        opt
        for param in COMMANDS[path].params
        if param.param_type_name == "option"
        for opt in param.opts
        if opt.startswith("--") and opt not in COMMON and not re.search(re.escape(opt) + r"(?![\w-])", text)
    ]
    assert not missing, f"README's section on `smva {' '.join(path)}` lacks {', '.join(missing)}"


def test_the_common_options_are_introduced():
    assert "`--db`" in README and "--help" in README
