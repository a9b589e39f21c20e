"""Errors that reach the user as one line and exit code 2 (see smolmamba_cli.cli.main), and how library
messages name a parameter: as the library names it, or inside a command as the option's flag.

Library code never writes a flag. A message that asks for a parameter (a bad value, or a remedy such as
"pass allow_sim_drift=True") writes it with `param`; a command decorated with commands.common.flag_errors
makes `param` spell its flags for the command's duration (--allow-sim-drift), so the same message reads
right for a library caller and for the user of the CLI: errors, warnings and report notes alike.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from contextvars import ContextVar

# None: the library's spelling; else the flag of each parameter whose option is not `--` + its dashed name.
_flags: ContextVar[Mapping[str, str] | None] = ContextVar("smva_flags", default=None)


def param(name: str, value: object = None) -> str:
    """Parameter `name` as a message names it, with `value` when the message asks to set it (True for a
    switch, or a placeholder such as "DIR"): allow_sim_drift=True, vlm=DIR or max_steps for a library
    caller; --allow-sim-drift, --vlm DIR or --max-steps inside a command (see `naming_flags`)."""
    flags = _flags.get()
    if flags is None:
        return name if value is None else f"{name}={value}"
    flag = flags.get(name) or "--" + name.replace("_", "-")
    return flag if value is None or value is True else f"{flag} {value}"


@contextlib.contextmanager
def naming_flags(flags: Mapping[str, str]) -> Iterator[None]:
    """Within the block, `param` spells CLI flags: `flags` maps the parameters whose option has another name
    (level: --ci); every other one is `--` + the parameter with dashes (max_steps: --max-steps)."""
    token = _flags.set(dict(flags))
    try:
        yield
    finally:
        _flags.reset(token)


class UserError(Exception):
    """Bad input or a state the user must fix; the message names the problem."""


class ParamError(UserError):
    """A bad value of a library function's parameter: "level must be ..." for a library caller, "--ci must
    be ..." in a command (the parameter as `param` spells it where the error is raised)."""

    def __init__(self, name: str, problem: str):
        self.param, self.problem = name, problem
        super().__init__(f"{param(name)} {problem}")
