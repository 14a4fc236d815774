"""Every notebook in notebooks/ runs, in quick mode, without Jupyter.

The .ipynb JSON is parsed and its code cells are executed in order in one namespace (what a
kernel does, minus the display machinery), with ``PROX_DRAKE_QUICK=1`` for small sizes, so the
tour cannot rot and no extra packages are needed.  Cells using IPython magics (``%``/``!``)
would be rejected: the notebooks keep to plain Python.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


def code_cells(path: Path) -> list[str]:
    nb = json.loads(path.read_text())
    assert nb.get("nbformat") == 4, f"{path.name}: not an nbformat-4 notebook"
    cells = []
    for i, cell in enumerate(nb["cells"]):
        assert cell["cell_type"] in ("code", "markdown", "raw"), f"{path.name} cell {i}: {cell['cell_type']}"
        assert "id" in cell and "metadata" in cell and "source" in cell
        if cell["cell_type"] == "code":
            assert cell.get("outputs") == [], f"{path.name} cell {i}: commit notebooks without outputs"
            src = "".join(cell["source"]) if isinstance(cell["source"], list) else cell["source"]
            assert not any(line.lstrip().startswith(("%", "!")) for line in src.splitlines()), \
                f"{path.name} cell {i}: IPython magics cannot run in CI"
            cells.append(src)
    return cells


def test_there_is_a_tour():
    assert any(p.name == "tour.ipynb" for p in NOTEBOOKS)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs_in_quick_mode(path, tmp_path, monkeypatch):
    monkeypatch.setenv("PROX_DRAKE_QUICK", "1")
    monkeypatch.setenv("PROX_DRAKE_TOUR_DIR", str(tmp_path / "work"))
    monkeypatch.chdir(tmp_path)
    namespace = {"__name__": "__main__"}
    for i, src in enumerate(code_cells(path)):
        try:
            exec(compile(src, f"{path.name}[cell {i}]", "exec"), namespace)
        except Exception as exc:  # name the cell: the traceback alone points into exec
            raise AssertionError(f"{path.name}: code cell {i} failed: {exc!r}") from exc
    if path.name == "tour.ipynb":
        work = tmp_path / "work"
        assert (work / "review.html").stat().st_size > 1_000_000
        assert list((work / "overlays").glob("*.png"))
        assert namespace["summary"].failed == []
        assert namespace["report"]["methods"]["prox-gn"]["summary"]
