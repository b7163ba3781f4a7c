"""What the notebook tests share: run a notebook against a results directory and read what
its cells showed."""

from pathlib import Path

import nbformat
from nbclient import NotebookClient


def run_notebook(path: Path, results: Path, monkeypatch) -> dict:
    """Execute the notebook at ``path`` with ``$MJX_REACH_RESULTS`` = ``results``; returns
    ``{last line of a code cell's source: the cell}`` and, under ``None``, the code cells."""
    monkeypatch.setenv("MJX_REACH_RESULTS", str(results))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    ).execute()
    code = [c for c in nb.cells if c.cell_type == "code"]
    cells: dict = {c.source.strip().splitlines()[-1]: c for c in code}
    cells[None] = code
    return cells


def shown_text(cell) -> str:
    return "".join(o.get("text", "") for o in cell.outputs)


def table_rows(cell) -> int:
    """How many body rows the HTML table a cell showed has."""
    html = "".join(o.get("data", {}).get("text/html", "") for o in cell.outputs)
    return html[html.index("<tbody>") : html.index("</tbody>")].count("<tr>")


def shows_figure(cell) -> bool:
    shown = [o.get("data", {}) for o in cell.outputs]
    return any("image/png" in d or "Figure" in d.get("text/plain", "") for d in shown)
