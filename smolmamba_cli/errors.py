"""Errors that reach the user as one line and exit code 2 (see smolmamba_cli.cli.main)."""


class UserError(Exception):
    """Bad input or a state the user must fix; the message names the problem."""


class ParamError(UserError):
    """A bad value of a library function's parameter, named as the library names it ("level must be ...").

    A command says the flag of its option instead (commands.common.flag_errors), so that the library
    never speaks in terms of one interface."""

    def __init__(self, param: str, problem: str):
        self.param, self.problem = param, problem
        super().__init__(f"{param} {problem}")
