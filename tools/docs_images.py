"""Make the pictures of the documentation's setup pages (``docs/images/<setup>.png``).

Each picture is the one ``spmhd run`` writes for the command in ``COMMANDS`` (small
sizes, a minute or two each on 2 cores); ``docs/setups.md`` shows each under its setup,
with the command.  From the repository root::

    python tools/docs_images.py              # every setup
    python tools/docs_images.py mhd-rotor    # some of them

Each run is its own ``spmhd run`` process in a temporary folder; its picture is copied
to ``docs/images/<name>.png``.
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
IMAGES = ROOT / "docs" / "images"

# picture name -> the arguments of ``spmhd run``
COMMANDS = {
    "brio-wu": ["shocktube", "--set", "preset=brio-wu", "--set", "nx=200"],
    "divergence-advection": ["divergence-advection", "--set", "divb_form=conservative"],
    "isolated-wave": ["isolated-wave", "--set", "nx=160"],
    "orszag-tang": ["orszag-tang", "--set", "ndim=2", "--set", "nx=64"],
    "alfven-wave": ["alfven-wave", "--set", "nx=32"],
    "current-loop": ["current-loop", "--set", "nx=64"],
    "mhd-rotor": ["mhd-rotor", "--set", "nx=50"],
    "mhd-blast": ["mhd-blast", "--set", "nx=64"],
}


def command(name: str) -> str:
    """The command line that makes picture ``name``, as the docs print it."""
    return "spmhd run " + " ".join(COMMANDS[name])


def make(name: str) -> Path:
    """Run ``COMMANDS[name]`` and copy its picture to ``docs/images/<name>.png``."""
    with tempfile.TemporaryDirectory() as tmp:
        args = [sys.executable, "-m", "spmhd_jax.cli", "run", *COMMANDS[name], "--out", tmp]
        subprocess.run(args, check=True, cwd=ROOT)
        (png,) = Path(tmp).glob("*.png")
        IMAGES.mkdir(parents=True, exist_ok=True)
        return Path(shutil.copyfile(png, IMAGES / f"{name}.png"))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help=f"pictures to make (default: all of {', '.join(COMMANDS)})")
    args = parser.parse_args(argv)
    unknown = [n for n in args.names if n not in COMMANDS]
    if unknown:
        parser.error(f"unknown picture(s) {unknown}; choose from {list(COMMANDS)}")
    for name in args.names or COMMANDS:
        print(f"{command(name)} -> {make(name).relative_to(ROOT)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
