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


# The page's markup exactly, on a hand-made Report (no database, no figures drawn): fast enough for mutation
# testing (`make mutate`), and each escape, tag and attribute is pinned, not only the tags' balance.
def _report(tmp_path):
    from smolmamba_cli.report.document import Figure, Listing, Report
    from smolmamba_cli.report.tables import Column, Group, Mean, Table, Text

    (tmp_path / "f.png").write_bytes(b"\x89PNG<&>")
    table = Table(
        name="t<1>",
        title="Rates & <drops>",
        columns=[Column(Text("suite"), numeric=False), Column(Text(NASTY)), Column(Text("B0"))],
        sections=[
            [[Text("a<b"), Mean(50.0, bold=True), Mean(25.0)], [Text("e"), Mean(2.0), Mean(3.0)]],
            [[Text("c&d"), Mean(1.0), None]],
        ],
        caption="own <caption>",
        groups=[Group(None, 1), Group(Text("N=1 & <2>"), 2)],
        notes=["note 'one'"],
    )
    listings = [Listing("Runs <all>", ["model", "seed"], [[NASTY, "0"], ["B0", "1"]]), Listing("Probes", ["x"], [])]
    return Report(
        title=TITLE,
        source="sqlite:///r&.db",
        generated="2026-01-01 00:00 UTC",
        tables=[table],
        tables_command="smva stats --candidate 'M<1&>'",
        markdown_command="smva stats --format markdown",
        latex_command="smva stats --format latex",
        figures=[Figure("f.png", 'fig "<1>"', "smva plot --out 'a&b'")],
        warnings=[f"{NASTY} lacks a rollout"],
        provenance=listings,
        notes=["see <here>"],
    )


def test_the_html_of_each_block_is_escaped_exactly(tmp_path):
    import base64
    import dataclasses

    from smolmamba_cli.report import html
    from smolmamba_cli.report.tables import MISSING, Text

    page = html.render(_report(tmp_path), tmp_path)
    label = escape(NASTY)
    png = base64.b64encode(b"\x89PNG<&>").decode()
    table = (
        '<table id="table-t&lt;1&gt;"><caption>Rates &amp; &lt;drops&gt;</caption><thead>'
        '<tr><th class="group" colspan="1"></th><th class="group" colspan="2">N=1 &amp; &lt;2&gt;</th></tr>'
        f'<tr><th class="label">suite</th><th class="num">{label}</th><th class="num">B0</th></tr></thead>'
        '<tbody><tr><td class="label">a&lt;b</td><td class="num"><strong>50.0</strong></td>'
        '<td class="num">25.0</td></tr><tr><td class="label">e</td><td class="num">2.0</td><td class="num">3.0</td>'
        "</tr></tbody>"
        f'<tbody><tr><td class="label">c&amp;d</td><td class="num">1.0</td><td class="num">{MISSING}</td></tr></tbody>'
        '</table><p class="note">own &lt;caption&gt;</p><p class="note">note &#x27;one&#x27;</p>'
    )
    body = [
        f"<h1>{escape(TITLE)}</h1>",
        '<p class="meta">From sqlite:///r&amp;.db, 2026-01-01 00:00 UTC.</p>',
        '<p class="note">see &lt;here&gt;</p>',
        "<h2>Warnings</h2>",
        f'<p class="warning">{label} lacks a rollout</p>',
        "<h2>Tables</h2>",
        table,
        '<p class="note">Reproduce (on the terminal; as Markdown, as this page&#x27;s Markdown twin holds them; '
        "as LaTeX):</p>",
        "<pre><code>smva stats --candidate &#x27;M&lt;1&amp;&gt;&#x27;</code></pre>",
        "<pre><code>smva stats --format markdown</code></pre>",
        "<pre><code>smva stats --format latex</code></pre>",
        "<h2>Figures</h2>",
        "<figure><figcaption>fig &quot;&lt;1&gt;&quot;</figcaption>"
        f'<img alt="fig &quot;&lt;1&gt;&quot;" src="data:image/png;base64,{png}">'
        "<pre><code>smva plot --out &#x27;a&amp;b&#x27;</code></pre></figure>",
        "<h2>Provenance</h2>",
        '<table class="listing"><caption>Runs &lt;all&gt;</caption><thead><tr><th>model</th><th>seed</th></tr>'
        f"</thead><tbody><tr><td>{label}</td><td>0</td></tr><tr><td>B0</td><td>1</td></tr></tbody></table>",
        '<table class="listing"><caption>Probes</caption><thead><tr><th>x</th></tr></thead><tbody></tbody>'
        '</table><p class="note">none recorded</p>',
    ]
    head = (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{escape(TITLE)}</title><style>{html.STYLE}</style></head>\n<body>\n"
    )
    assert page == head + "\n".join(body) + "\n</body></html>\n"
    assert html_errors(page) == []
    with pytest.raises(ValueError, match="unknown block 'chart'"):
        html._block("chart", None, tmp_path)
    short = dataclasses.replace(_report(tmp_path).tables[0], sections=[[[Text("a row of one cell")]]])
    with pytest.raises(ValueError):  # a row must have a cell per column, not lose the rest silently
        html.table_html(short)
