"""How messages name parameters: the library's names for a library caller, the flags inside a command."""

import ast
import re
from pathlib import Path

import pytest

from smolmamba_cli.commands.common import flag_errors
from smolmamba_cli.errors import ParamError, naming_flags, param

PACKAGE = Path(__file__).resolve().parents[1] / "smolmamba_cli"


def spelled() -> list[str]:
    return [param("max_steps"), param("allow_sim_drift", True), param("vlm", "DIR"), param("level")]


def test_param_is_the_parameter_for_a_library_caller_and_the_flag_in_a_command():
    assert spelled() == ["max_steps", "allow_sim_drift=True", "vlm=DIR", "level"]
    with naming_flags({"level": "--ci"}):
        assert spelled() == ["--max-steps", "--allow-sim-drift", "--vlm DIR", "--ci"]
        with naming_flags({}):  # a command run inside another names its own flags, then the outer's again
            assert param("level") == "--level"
        assert str(ParamError("level", "must be in (0, 1)")) == "--ci must be in (0, 1)"
    assert str(ParamError("level", "must be in (0, 1)")) == "level must be in (0, 1)"


def test_flag_errors_names_the_flags_while_the_command_runs():
    @flag_errors(per_episode="--frames-per-episode")
    def command(value: int):
        raise ParamError("per_episode", f"must be >= 1, got {value}")

    with pytest.raises(ParamError, match="^--frames-per-episode must be >= 1, got 0$") as refused:
        command(0)
    assert (refused.value.param, refused.value.problem) == ("per_episode", "must be >= 1, got 0")
    assert param("per_episode") == "per_episode"  # only while it runs


def _raised_messages(tree: ast.AST):
    """The string parts of each `raise SomeError(...)` message."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Raise) and isinstance(node.exc, ast.Call):
            for arg in node.exc.args:
                for part in ast.walk(arg):
                    if isinstance(part, ast.Constant) and isinstance(part.value, str):
                        yield node.lineno, part.value


def test_library_errors_name_no_flag():
    """A `raise` outside the command layer names a parameter through `param`, never a flag (messages built
    elsewhere, such as a report's notes, are not scanned)."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        if rel.startswith("commands/") or rel == "cli.py":
            continue
        for line, text in _raised_messages(ast.parse(path.read_text())):
            if re.search(r"(^|[\s(`'\"])--[a-z]", text):
                found.append(f"{rel}:{line}: {text}")
    assert found == []
