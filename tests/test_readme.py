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


def test_the_layout_names_every_module_where_it_lives():
    """Each folder's entry of the README's Layout names every module in it (commands/ and migrations/ are
    named as groups), so the layout follows the tree when modules are added or moved."""
    block = README.split("## Layout", 1)[1].split("```")[1]
    entries, current = {}, None
    for line in block.splitlines():
        if re.match(r"  \S", line):  # an entry: a folder or modules of the package's root
            current = line.split()[0].rstrip(",")
            entries[current] = line
        elif current is not None and line.startswith("   "):
            entries[current] += "\n" + line
    package = Path(__file__).parents[1] / "smolmamba_cli"
    unnamed = []
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package)
        if path.name in ("__init__.py", "__main__.py") or rel.parts[0] in ("commands", "migrations"):
            continue
        folder = rel.parts[0] + "/" if len(rel.parts) > 1 else None
        if rel.parts[0] == "policies":  # one entry per policy family's package
            folder = f"policies/{rel.parts[1]}/"
        text = entries.get(folder, "") if folder else "\n".join(t for k, t in entries.items() if "/" not in k)
        if not re.search(rf"\b{re.escape(path.stem)}\b", text):
            unnamed.append(str(rel))
    assert unnamed == []
