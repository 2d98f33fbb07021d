"""Every notebook in notebooks/ runs top to bottom at a small size.

The code cells are executed in order in one namespace (no Jupyter needed in CI), at the
size each notebook ships with (``SPMHD_NX`` unset; it is what a reader sets for full size),
except where ``TEST_SIZES`` sets a smaller one: the Orszag-Tang notebook's two 64² runs
are tests/test_orszag_tang.py's own, so here it runs at 32².
"""
import json
from pathlib import Path

import matplotlib
import pytest

TEST_SIZES = {"orszag_tang.ipynb": "32"}
NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))


# the gradient study notebook takes minutes: under -m slow
@pytest.mark.parametrize("path", [pytest.param(p, marks=pytest.mark.slow) if p.stem == "gradient_study" else p
                                  for p in NOTEBOOKS], ids=lambda p: p.name)
def test_notebook_runs(path, monkeypatch, tmp_path):
    matplotlib.use("Agg")
    if path.name in TEST_SIZES:
        monkeypatch.setenv("SPMHD_NX", TEST_SIZES[path.name])
    else:
        monkeypatch.delenv("SPMHD_NX", raising=False)
    monkeypatch.chdir(tmp_path)
    nb = json.loads(path.read_text())
    assert not any(c.get("outputs") for c in nb["cells"] if c["cell_type"] == "code"), "commit notebooks without outputs"
    namespace = {"__name__": "__main__"}
    for i, cell in enumerate(c for c in nb["cells"] if c["cell_type"] == "code"):
        source = "".join(cell["source"])
        exec(compile(source, f"{path.name}[cell {i}]", "exec"), namespace)


def test_there_are_notebooks():
    assert NOTEBOOKS
