"""`smva report`'s HTML under adversarial text: labels and warnings holding HTML's specials are escaped,
and the markup is well formed without a browser's repairs (a strict parse that checks tag balance)."""

from __future__ import annotations

import re
import shlex
from html import escape
from html.parser import HTMLParser

import pytest
from helpers.records import make_records
from typer.testing import CliRunner

from smolmamba_cli.cli import app
from smolmamba_cli.report import markdown
from smolmamba_cli.results.store import Store

NASTY = "M<1&>\"'"  # a model label: in column headers, the paired column, a warning and the runs listing
TITLE = "Mamba & attention <draft> \"v2\" 'β'"
VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source", "track", "wbr"}


class StrictHTML(HTMLParser):
    """Every element closed in order (no implied end tags), void elements never closed, and no raw `<` or
    `>` left in text: what a browser would silently repair is an error here."""

    def __init__(self):
        super().__init__(convert_charrefs=False)  # text as written, entities apart
        self.stack: list[str] = []
        self.errors: list[str] = []

    def _error(self, message: str) -> None:
        self.errors.append(f"line {self.getpos()[0]}: {message}")

    def handle_starttag(self, tag, attrs):
        if tag not in VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag, attrs):
        if tag not in VOID:
            self._error(f"<{tag}/> is not a void element")

    def handle_endtag(self, tag):
        if tag in VOID:
            self._error(f"</{tag}> closes a void element")
        elif not self.stack or self.stack[-1] != tag:
            self._error(f"</{tag}> where <{self.stack[-1] if self.stack else 'nothing'}> is open")
        else:
            self.stack.pop()

    def handle_data(self, data):
        if "<" in data or ">" in data:
            self._error(f"raw < or > in text: {data[:60]!r}")

    def unknown_decl(self, data):
        self._error(f"unknown declaration {data[:60]!r}")


def html_errors(text: str) -> list[str]:
    parser = StrictHTML()
    parser.feed(text)
    parser.close()
    return parser.errors + [f"<{tag}> never closed" for tag in parser.stack]


@pytest.mark.parametrize(
    "bad",
    [
        "<table><tbody><tr><td>1</td></tbody></table>",  # </tr> dropped
        "<table><tbody><tr><td>1</td></tr></table>",  # </tbody> dropped
        "<p>a <b>b</p></b>",
        "<p>M<1&>\"'</p>",
        "<img src=x></img>",
    ],
)
def test_the_strict_parse_refuses_what_browsers_repair(bad):
    assert html_errors(bad)
    assert html_errors('<!DOCTYPE html><p>a &lt;b&gt; &amp; <img alt="&quot;"><br></p>') == []


@pytest.fixture(scope="module")
def pages(tmp_path_factory):
    d = tmp_path_factory.mktemp("nasty")
    records = make_records(
        models=("B0", NASTY),
        seeds=(0, 1),
        suites=("libero_goal", "libero_object"),
        tasks=(0, 1),
        horizons=(1, 50),
        trials=(0, 1, 2),
        success=lambda m, s, su, t, h, k: (s + t + k + h + len(m)) % 3 > 0,
    )
    missing = next(i for i, r in enumerate(records) if r.model == NASTY)
    with Store(d / "r.db") as store:
        store.add_records(records[:missing] + records[missing + 1 :])  # a warning that names the label
    out = d / "report"
    args = ["report", "--db", str(d / "r.db"), "--out", str(out), "--resamples", "100", "--candidate", NASTY]
    result = CliRunner().invoke(app, [*args, "--title", TITLE])
    assert result.exit_code == 0, result.output
    return (out / "report.html").read_text(), (out / "report.md").read_text()


def test_labels_title_and_warnings_are_escaped(pages):
    text, md = pages
    assert NASTY not in text and "<1&>" not in text and "<draft>" not in text
    label = escape(NASTY)  # M&lt;1&amp;&gt;&quot;&#x27;
    assert f'<th class="num">{label}</th>' in text  # a column of the tables
    assert f"{label}−B0 [95% CI]" in text  # the paired difference's header
    assert f"<td>{label}</td>" in text  # the runs listing
    warnings = [line for line in text.splitlines() if line.startswith('<p class="warning">')]
    assert warnings and all(label in w for w in warnings), warnings
    assert f"<title>{escape(TITLE)}</title>" in text and f"<h1>{escape(TITLE)}</h1>" in text
    prose = re.sub(r"```sh\n.*?\n```", "", md, flags=re.S)  # a code block is literal: commands as typed
    assert "<1&>" not in prose and "<draft>" not in prose
    commands = re.findall(r"```sh\n(.*?)\n```", md, flags=re.S)
    assert any(shlex.split(c)[shlex.split(c).index("--candidate") + 1] == NASTY for c in commands if "--candidate" in c)
    assert markdown.escape(NASTY) == "M&lt;1&amp;&gt;\"'" and markdown.escape(NASTY) in md
    assert markdown.escape("&lt;") == "&amp;lt;"  # an entity in a label stays text


def test_the_page_is_well_formed(pages):
    assert html_errors(pages[0]) == []
