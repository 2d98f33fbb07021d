"""The documentation site builds without a warning (``mkdocs build --strict``).

Runs where the ``docs`` extra is installed (``pip install -e ".[docs]"``), and is
skipped otherwise.
"""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

pytest.importorskip("mkdocs")
pytest.importorskip("material")
pytest.importorskip("mkdocstrings")
pytest.importorskip("mkdocs_jupyter")


def test_mkdocs_build_strict(tmp_path):
    site = tmp_path / "site"
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(site)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    assert (site / "index.html").is_file() and (site / "api" / "index.html").is_file()


def test_every_setup_page_shows_the_picture_its_command_makes():
    """Each setup's section in docs/setups.md shows a picture of docs/images that
    tools/docs_images.py makes with the command printed under it."""
    import importlib.util

    from spmhd_jax import setups

    spec = importlib.util.spec_from_file_location("docs_images", ROOT / "tools" / "docs_images.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    text = (ROOT / "docs" / "setups.md").read_text(encoding="utf-8")
    by_setup = {s.split("`", 1)[0]: s for s in text.split("\n## `")[1:]}
    for name in setups.SETUPS:
        section = by_setup[name]
        pictures = [p for p in tool.COMMANDS if f"](images/{p}.png)" in section]
        assert len(pictures) == 1, (name, pictures)
        (picture,) = pictures
        assert tool.COMMANDS[picture][0] == name, (name, tool.COMMANDS[picture])
        assert f"`{tool.command(picture)}`" in section, name
        assert (ROOT / "docs" / "images" / f"{picture}.png").stat().st_size > 20_000, picture
