"""The notebooks run top to bottom (executed in a temporary folder) and show their figures."""

import shutil
from pathlib import Path

import nbclient
import nbformat
import pytest

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"


@pytest.mark.parametrize("name", sorted(p.name for p in NOTEBOOKS.glob("*.ipynb")))
def test_notebook_executes_and_shows_figures(name, tmp_path):
    shutil.copy(NOTEBOOKS / name, tmp_path / name)
    nb = nbformat.read(tmp_path / name, as_version=4)
    for cell in nb.cells:  # the committed outputs must not count: run from a clean slate
        if cell.cell_type == "code":
            cell.outputs = []
    client = nbclient.NotebookClient(
        nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()  # raises CellExecutionError on the first failing cell
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    images = [o for o in outputs if o.output_type in ("display_data", "execute_result")
              and any(k.startswith("image/") or k == "text/html" for k in o.get("data", {}))]
    assert images, f"{name} shows no figure inline"
    if name == "quickstart.ipynb":  # the interactive 3D view (rigjax.view), a plotly figure
        assert any("application/vnd.plotly.v1+json" in o.get("data", {}) for o in outputs)
    made = [p.name for p in tmp_path.iterdir() if p.name != name and not p.name.startswith(".")]
    assert made, f"{name} wrote nothing next to itself"
