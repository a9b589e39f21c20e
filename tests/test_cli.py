"""The `smva` entry point: usage errors are typer's short message and exit 2, never a traceback."""

import pytest
from conftest import smva


@pytest.mark.parametrize(
    "args, message",
    [
        (["stats", "--nope"], "Error: No such option: --nope"),
        (["stats", "--resamples", "abc"], "Error: Invalid value for '--resamples': 'abc' is not a valid int."),
        (["nocmd"], "Error: No such command 'nocmd'."),
    ],
)
def test_a_usage_error_is_a_message_and_exit_2(args, message):
    r = smva(*args)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1] == message and "Usage: " in r.stderr
