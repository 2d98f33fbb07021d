"""Benchmark scripts, each ``python -m benchmarks.<name>``; they write JSON into results/
(or the directory ``SPMHD_BENCH_RESULTS`` names: the tests' smoke runs write there).

Their compile times are cold: importing the package turns spmhd_jax's default persistent
compilation cache off (``SPMHD_JAX_CACHE=off``, inherited by the scripts' subprocesses)
unless the caller set ``SPMHD_JAX_CACHE`` or ``JAX_COMPILATION_CACHE_DIR`` (``benchmarks.cost
--cache`` times the cached compile in a cache of its own)."""
import json
import os
import platform
import sys
from pathlib import Path

os.environ.setdefault("SPMHD_JAX_CACHE", "off")

RESULTS = Path(__file__).resolve().parent / "results"


def write_results(name: str, payload: dict, argv=None) -> Path:
    """``payload`` plus a description of the machine and the command line, as
    ``<name>.json`` in ``results/`` (or in ``$SPMHD_BENCH_RESULTS``)."""
    out = Path(os.environ.get("SPMHD_BENCH_RESULTS", RESULTS))
    out.mkdir(parents=True, exist_ok=True)
    meta = dict(machine=platform.machine(), cpus=os.cpu_count(), python=platform.python_version(),
                argv=sys.argv[1:] if argv is None else list(argv))
    path = out / f"{name}.json"
    path.write_text(json.dumps(dict(meta=meta, **payload), indent=2))
    print(f"written {path}")
    return path


def read_reply(proc) -> dict:
    """The next JSON line a worker subprocess (``subprocess.Popen`` with text pipes)
    writes to its stdout; ``RuntimeError`` if it stopped instead."""
    line = proc.stdout.readline()
    if not line:
        raise RuntimeError("a worker stopped (see its error above)")
    return json.loads(line)


def run_child(cmd, what: str, env=None) -> dict:
    """Run ``cmd`` (a benchmark's own ``--one``/``--child`` mode) from the repository root
    and return the JSON of its last stdout line; on failure print its stderr's end and
    exit with ``what`` named."""
    import subprocess

    res = subprocess.run(cmd, capture_output=True, text=True, cwd=Path(__file__).resolve().parent.parent,
                         env=dict(os.environ) if env is None else env)
    if res.returncode != 0:
        print(res.stderr[-3000:], file=sys.stderr)
        raise SystemExit(f"{what} failed")
    return json.loads(res.stdout.strip().splitlines()[-1])
