"""What a run needs before anything is allocated: its peak memory and a rough wall-clock
time, and the checks that refuse a request the machine cannot hold.

Memory of a run of N particles in d dimensions, hydrodynamics or MHD (the peak resident
set of a process that builds the scene, compiles and runs the chunks and writes a
restart snapshot, as ``spmhd run`` does):

    M(N) = STARTUP_BYTES + BYTES_PER_PARTICLE[d, mhd] · N

Time:

    T ≈ NS_PER_PARTICLE_STEP[d, mhd] · N · n_steps,   n_steps ≈ (t_end − t) / Δt₀,
    Δt₀ = C_cour min_a h_a / (c_f,a + |v_a|)

with c_f² = c_s² + |B|²/(μ0 ρ), c_s² = γ(γ−1)u (c_s = Params.cs_iso for the isothermal
EOS) and ρ_a ≈ m_a (h_fact/h_a)^d: the Courant step of the initial state with a signal
speed of the fast speed plus the flow speed, the Δt of the first step within a factor
of about two (shocks raise the signal speed later, so the estimate is low where they
form).  A run that already has a Δt (a restart) uses it.

The constants were measured on one machine of the kind that runs the tests (2 cores of
an x86-64 server shared with other work, float64, the CLI's devices: here two) by

    python -m benchmarks.footprint --chunks 5

(``benchmarks/footprint.py``: the Sod and Brio-Wu tubes, the 2D Orszag-Tang vortex
without and with its field and the 3D slab, each at two sizes, 22,500-180,000
particles; the table is in docs/performance.md).  The slope of two peaks is good to
about ±20 % (the compiled programs' share of each peak varies by some 50 MB).  The time
is the process CPU time, which other work on the machine changes little.  They hold for
the M4 kernel at its default h_fact; kernels of wider support hold more neighbours, and
the time is scaled by (R h_fact / 2.4)^d for them.  On other machines, with other
devices or in float32, the time differs by a factor of a few: it is meant to tell
minutes from days.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# peak resident memory: start-up (JAX, the compiled programs: the largest intercept of
# the fits, 0.56-0.75 GB) and bytes per particle (the slopes)
STARTUP_BYTES = 0.75e9
BYTES_PER_PARTICLE = {
    (1, False): 2974.0,
    (1, True): 2256.0,
    (2, False): 967.0,
    (2, True): 1227.0,
    (3, False): 1544.0,
    (3, True): 1706.0,
}
# process CPU time (all threads) per particle per step: the wall time of a run with one
# core to itself, an upper bound where it has more
NS_PER_PARTICLE_STEP = {
    (1, False): 2054.0,
    (1, True): 1656.0,
    (2, False): 1589.0,
    (2, True): 2303.0,
    (3, False): 5608.0,
    (3, True): 5704.0,
}
# the support (kernel radius × h_fact) the constants were measured with: M4 at h_fact 1.2
MEASURED_SUPPORT = 2.0 * 1.2
# runs estimated to take longer than this many seconds are confirmed first (the CLI)
LONG_RUN_S = 3600.0


@dataclass(frozen=True)
class Size:
    """A run's particle count ``n`` in ``ndim`` dimensions, with a field or without."""

    n: int
    ndim: int
    mhd: bool

    @property
    def memory(self) -> float:
        """Its estimated peak memory in bytes, ``memory_bytes``."""
        return memory_bytes(self.n, self.ndim, self.mhd)

    @property
    def kind(self) -> str:
        return f"{self.ndim}D {'MHD' if self.mhd else 'hydro'}"


def _float(n) -> float:
    """``n`` as a float, inf beyond the float range (a count of any size)."""
    try:
        return float(n)
    except OverflowError:
        return float("inf")


def count(n: int) -> str:
    """'1,234,567', or '1.23e+20' from 10^15 on (exactly, for an int of any size)."""
    if n < 10**15:
        return f"{n:,}"
    digits = str(int(n))
    return f"{digits[0]}.{digits[1:3]}e+{len(digits) - 1}"


def memory_bytes(n: int, ndim: int, mhd: bool) -> float:
    """M(N) = STARTUP_BYTES + BYTES_PER_PARTICLE[ndim, mhd] · N (module docstring)."""
    if (ndim, bool(mhd)) not in BYTES_PER_PARTICLE:
        raise ValueError(f"sizing: ndim={ndim!r} must be 1, 2 or 3")
    return STARTUP_BYTES + BYTES_PER_PARTICLE[ndim, bool(mhd)] * _float(n)


def _meminfo_available():
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _cgroup_room():
    """What the process's cgroup (v2) still allows: memory.max − memory.current, None
    where there is no limit or no cgroup file."""
    try:
        folder = Path("/sys/fs/cgroup") / Path("/proc/self/cgroup").read_text().strip().split("::")[-1].lstrip("/")
        limit = (folder / "memory.max").read_text().strip()
        if limit == "max":
            return None
        return int(limit) - int((folder / "memory.current").read_text().strip())
    except (OSError, ValueError, IndexError):
        return None


def available_memory() -> tuple[float, str]:
    """(bytes, where from): the memory a new run may take, the smallest of MemAvailable
    (/proc/meminfo) and the room left under a cgroup memory limit; the free physical pages
    (``os.sysconf``) where neither is readable."""
    found = []
    avail = _meminfo_available()
    if avail is not None:
        found.append((float(avail), "MemAvailable"))
    room = _cgroup_room()
    if room is not None:
        found.append((float(max(room, 0)), "the cgroup's memory.max"))
    if not found:
        try:
            found.append((float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")), "free pages"))
        except (ValueError, OSError, AttributeError):
            return float("inf"), "unknown"
    return min(found)


def _bytes(b: float) -> str:
    if not np.isfinite(b):
        return "more than any machine has"
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if b >= scale:
            return f"{b / scale:.3g} {unit}"
    return f"{b / 1e3:.3g} kB"


def check_memory(size: Size, what: str) -> None:
    """A one-line ValueError when ``size``'s estimated memory exceeds ``available_memory``,
    naming the particle count, the estimate and the limit."""
    need = size.memory
    have, source = available_memory()
    if need > have:
        raise ValueError(f"{what}: {count(size.n)} particles ({size.kind}) need about {_bytes(need)} of memory "
                         f"({BYTES_PER_PARTICLE[size.ndim, size.mhd] / 1e3:.2g} kB per particle + "
                         f"{_bytes(STARTUP_BYTES)} start-up), more than the {_bytes(have)} available "
                         f"({source}); lower the resolution")


def initial_dt(scene) -> float:
    """Δt₀ = C_cour min_a h_a / (c_f,a + |v_a|) of the scene's state (module docstring),
    in numpy from the State alone."""
    s, config, params = scene.state, scene.config, scene.params
    h = np.asarray(s.h, dtype=np.float64)
    m = np.asarray(s.m, dtype=np.float64)
    v = np.asarray(s.v, dtype=np.float64)
    rho = m * (float(params.hfact) / h) ** config.ndim
    if config.eos == "isothermal":
        cs2 = np.full_like(h, float(params.cs_iso) ** 2)
    else:
        gamma = float(params.gamma)
        cs2 = gamma * (gamma - 1.0) * np.maximum(np.asarray(s.u, dtype=np.float64), 0.0)
    vf2 = cs2
    if config.mhd and s.B is not None:
        B = np.asarray(s.B, dtype=np.float64)
        vf2 = cs2 + np.sum(B * B, axis=1) / (float(params.mu0) * rho)
    speed = np.sqrt(vf2) + np.sqrt(np.sum(v * v, axis=1))
    with np.errstate(divide="ignore"):
        dt = np.where(speed > 0, config.C_cour * h / np.where(speed > 0, speed, 1.0), np.inf)
    return float(np.min(dt))


def run_seconds(size: Size, steps: float, support: float = MEASURED_SUPPORT) -> float:
    """NS_PER_PARTICLE_STEP · N · steps, scaled by (support / MEASURED_SUPPORT)^d for a
    kernel of another support (kernel radius × h_fact)."""
    ns = NS_PER_PARTICLE_STEP[size.ndim, bool(size.mhd)] * (support / MEASURED_SUPPORT) ** size.ndim
    return 1e-9 * ns * _float(size.n) * float(steps)


def scene_size(scene) -> Size:
    return Size(scene.state.n, scene.config.ndim, bool(scene.config.mhd))


def estimate_run(scene, t_end: float, dt: float | None = None) -> dict:
    """The estimate of a run of ``scene`` to ``t_end``: ``steps`` (from ``dt``, the
    carry's next Δt where known, else ``initial_dt``), ``seconds`` and ``memory`` (bytes)."""
    size = scene_size(scene)
    dt = initial_dt(scene) if dt is None else float(dt)
    span = float(t_end) - float(scene.state.time)
    steps = span / dt if dt > 0 and np.isfinite(dt) else float("inf")
    support = scene.config.kernel_fn.radius * float(np.max(np.asarray(scene.params.hfact)))
    return dict(steps=steps, seconds=run_seconds(size, steps, support), memory=size.memory, size=size)


def duration(seconds: float) -> str:
    """'40 s', '12 min', '3.1 h', '2.5 days', '4.2e+03 years'."""
    if not np.isfinite(seconds):
        return "forever"
    for unit, scale in (("years", 3.15576e7), ("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if seconds >= scale:
            return f"{seconds / scale:.3g} {unit}"
    return f"{seconds:.2g} s"
