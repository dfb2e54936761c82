"""Execute every notebook in notebooks/ with small parameters.

Convention: a notebook reads `EMRM_QUICK` (set to "1" here) in its first code cell and
shrinks its sample counts and durations, so the whole set runs in CI's budget, and
`EMRM_HEADLESS` ("1" here and in `make notebooks`): nobody watches, so no live Meshcat.
The committed notebooks carry the outputs of `make notebooks` (full parameters).
"""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    monkeypatch.setenv("EMRM_QUICK", "1")
    monkeypatch.setenv("EMRM_HEADLESS", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.chdir(tmp_path)  # anything a notebook writes lands in a scratch dir
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=120, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_the_committed_notebook_carries_its_outputs(path):
    """Readable on a code host without running: every code cell executed in order, no
    error, and at least one figure or still stored."""
    nb = nbformat.read(path, as_version=4)
    cells = [c for c in nb.cells if c.cell_type == "code"]
    counts = [c.get("execution_count") for c in cells]
    assert None not in counts, f"{path.name}: unexecuted cells (run make notebooks)"
    assert counts == sorted(counts), f"{path.name}: cells executed out of order"
    outputs = [o for c in cells for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), f"{path.name}: no figure"
