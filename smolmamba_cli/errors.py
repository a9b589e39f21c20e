"""Errors that reach the user as one line and exit code 2 (see smolmamba_cli.cli.main)."""


class UserError(Exception):
    """Bad input or a state the user must fix; the message names the problem."""
