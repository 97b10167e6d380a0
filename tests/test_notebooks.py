"""The notebooks run, in their fast mode (tiny sizes), so that they cannot rot."""

import os
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = Path(__file__).parent.parent
#: the notebooks, and the studies' notebooks (which only read their committed results)
NOTEBOOKS = sorted(ROOT.glob("notebooks/*.ipynb")) + sorted(ROOT.glob("studies/*/*.ipynb"))
#: lines each notebook prints only when it got to its end with results
FINISHED = {"gradients_and_calibration.ipynb": ("recovered k_n", "contact.mu: start 0.35, fitted"),
            "drag_study.ipynb": "mean contacts of type a / b",
            "box_ladder.ipynb": "box ladder table done",
            "findings.ipynb": "findings table done"}


def _files_under(folder: Path) -> dict:
    """Every file under `folder`, by path, with its bytes."""
    return {f: f.read_bytes() for f in folder.rglob("*") if f.is_file()} if folder.is_dir() else {}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(path, monkeypatch):
    monkeypatch.setenv("JAXGRAN_FAST", "1")
    notebook = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(notebook, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(path.parent)}})
    # a study's notebook redraws its committed figures in its `figures` folder: put them back
    # as they were, so that running the tests leaves the checkout unchanged
    figures = path.parent / "figures"
    committed = _files_under(figures)
    try:
        client.execute()  # raises CellExecutionError with the cell's traceback on any failure
    finally:
        for file in set(figures.rglob("*")) - set(committed):
            if file.is_file():
                file.unlink()
        for file, data in committed.items():
            if not file.exists() or file.read_bytes() != data:
                file.write_bytes(data)
    outputs = "".join(o.get("text", "") for cell in notebook.cells if cell.cell_type == "code"
                      for o in cell.get("outputs", []))
    finished = FINISHED[path.name]
    for line in (finished,) if isinstance(finished, str) else finished:
        assert line in outputs
    assert os.environ["JAXGRAN_FAST"] == "1"
