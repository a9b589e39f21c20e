"""Whether written LaTeX tables compile."""

import subprocess
from pathlib import Path


def assert_latex_compiles(directory: Path, tex_name: str) -> None:
    """`\\input{tex_name}` compiles in an article with booktabs and amsmath: a PDF, no undefined macro."""
    (directory / "doc.tex").write_text(
        "\\documentclass{article}\n\\usepackage{booktabs,amsmath}\n"
        f"\\begin{{document}}\n\\input{{{tex_name}}}\n\\end{{document}}\n"
    )
    proc = subprocess.run(
        ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "doc.tex"],
        cwd=directory,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert (directory / "doc.pdf").read_bytes()[:5] == b"%PDF-"
    log = (directory / "doc.log").read_text(errors="replace")
    assert "Undefined control sequence" not in log and "Missing $" not in log
