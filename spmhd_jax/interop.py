"""Exchange with sarracen (Harris & Tricco 2023, JOSS 8, 5263): export a snapshot to a
``SarracenDataFrame`` for sarracen's rendering, and read sarracen data frames or
Phantom dumps (through ``sarracen.read_phantom``) as initial conditions.

sarracen is an optional dependency (``pip install spmhd-jax[viz]``, also in the
``test`` extra); it is imported only when these functions are called.

Columns written by ``to_sarracen``: ``x``, ``y``, ``z`` (as many as the snapshot has
dimensions), ``vx``, ``vy``, ``vz``, ``Bx``, ``By``, ``Bz``, ``rho``, ``P``, ``u``, ``h``,
``psi`` (ψ/c_h), ``alpha``, ``alpha_B``, ``divB`` (where the snapshot has the rates),
and ``m`` unless every particle has the same mass, which then goes to
``params['mass']`` (sarracen's and Phantom's convention for equal masses).  ``params``
also holds ``hfact``, ``kernel`` (our name), ``time`` and ``gamma``, and the frame's
``kernel`` is sarracen's kernel of the same shape and support (M4 → CubicSplineKernel,
M6 → QuinticSplineKernel; sarracen has no Wendland C4, so its cubic spline, also of
radius 2h, stands in with a warning).  μ0 = 1 in both codes' units (magnetic pressure
B²/2, as in Phantom), so B is exported unchanged.

Periodic boxes.  sarracen knows no periodic box: near a face of one, half of a pixel's
neighbours would be missing and its renders would darken towards the edges (ρ falls to a
third at a face without its normalisation, v_y = sin 2πx is off by 0.2 with it).
``to_sarracen`` therefore appends the periodic images (``Box.images``) of the particles
within the kernel's support, R h_max, of a periodic face along x or y (not along z: a
column through the box would count those twice), as rows with the column
``ghost`` = True (the particles' own rows: False), and puts the box in ``params``
(``box_lo``, ``box_hi``, ``periodic``); render over the box,
``sdf.render("rho", xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]))``, and the map is periodic up
to its edges.  ``from_sarracen`` drops the ghost rows.
"""
from __future__ import annotations

import warnings

import numpy as np

from .box import Box
from .io import snapshot_arrays
from .kernels import KERNEL_NAMES, get_kernel
from .state import State, make_state

_AXES = ("x", "y", "z")
_SARRACEN_KERNELS = {"m4": "CubicSplineKernel", "m6": "QuinticSplineKernel"}


def _sarracen():
    try:
        import sarracen
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError("spmhd_jax.interop needs sarracen: pip install 'spmhd-jax[viz]' "
                          "(or pip install sarracen)") from err
    return sarracen


def to_sarracen(snap, scene=None, kernel: str | None = None, hfact: float | None = None, ghosts: bool = True):
    """A ``sarracen.SarracenDataFrame`` of a snapshot (dict from ``io.load_snapshot``,
    a path, or a RunResult) with the columns and params listed in the module docstring.

    A RunResult does not carry its Config: pass its ``scene`` (for the kernel, h_fact, γ
    and box).  ``kernel`` and ``hfact`` override the snapshot's; sarracen needs hfact only
    to recompute ρ, which is exported anyway.  ``ghosts`` (default True): in a periodic
    box, the periodic images of the particles within R h_max of a face as extra rows
    with ``ghost`` = True (module docstring); False: the particles only.
    ``sdf.render('rho', xlim=..., ylim=...)`` then draws sarracen's interpolated map.
    """
    sarracen = _sarracen()
    a = snapshot_arrays(snap, scene)
    kernel = kernel or a["kernel"] or "m4"
    hfact = hfact if hfact is not None else a["hfact"]
    if kernel not in KERNEL_NAMES:
        raise ValueError(f"to_sarracen: kernel={kernel!r}; allowed {KERNEL_NAMES}")
    hfact = float(get_kernel(kernel).hfact if hfact is None else hfact)
    if not isinstance(ghosts, (bool, np.bool_)):
        raise ValueError(f"to_sarracen: ghosts={ghosts!r}; need True or False")
    d = a["x"].shape[1]
    box = a["box"]
    n = len(a["m"])
    index = np.arange(n)
    x = a["x"]
    if ghosts and box is not None and any(box.periodic[:2]):
        # along x and y, the plane sarracen renders by default (images along z would add
        # to every column through the box)
        plane = Box(box.lo, box.hi, tuple(p and k < 2 for k, p in enumerate(box.periodic)))
        image_x, image_index = plane.images(x, get_kernel(kernel).radius * float(np.max(a["h"])))
        x, index = np.concatenate([x, image_x]), np.concatenate([index, image_index])
    a = {k: (v[index] if isinstance(v, np.ndarray) and v.shape[:1] == (n,) else v) for k, v in a.items()
         if k != "x"} | {"x": x}
    cols = {ax: a["x"][:, k] for k, ax in enumerate(_AXES[:d])}
    cols |= {f"v{ax}": a["v"][:, k] for k, ax in enumerate(_AXES)}
    if "B" in a:
        cols |= {f"B{ax}": a["B"][:, k] for k, ax in enumerate(_AXES)}
    for k in ("rho", "P", "u", "h", "psi", "alpha", "alpha_B", "divB"):
        if k in a:
            cols[k] = a[k]
    params = dict(hfact=hfact, kernel=kernel, time=a["time"])
    if box is not None:
        params |= dict(box_lo=list(box.lo), box_hi=list(box.hi), periodic=list(box.periodic))
    if len(index) > n:
        cols["ghost"] = np.arange(len(index)) >= n
    if a["gamma"] is not None:
        params["gamma"] = float(a["gamma"])
    m = a["m"]
    if np.all(m == m[0]):
        params["mass"] = float(m[0])
    else:
        cols["m"] = m
    sdf = sarracen.SarracenDataFrame(cols, params=params)
    name = _SARRACEN_KERNELS.get(kernel)
    if name is None:
        warnings.warn(f"to_sarracen: sarracen has no {kernel!r} kernel; its cubic spline (radius 2h) is used "
                      "for rendering", UserWarning, stacklevel=2)
        name = "CubicSplineKernel"
    sdf.kernel = getattr(sarracen.kernels, name)()
    return sdf


def from_sarracen(sdf, ndim: int | None = None, u=None) -> State:
    """A State from a SarracenDataFrame (ours from ``to_sarracen``, or one read by any of
    sarracen's readers) where the fields exist.

    Required: the positions ``x`` (``y``, ``z`` for ``ndim`` ≥ 2, 3), ``h``, and the masses
    (column ``m`` or ``mass``, or ``params['mass']``), and ``u`` (column, or the ``u``
    argument: a scalar or an array).  Optional, zero if absent: ``vx``, ``vy``, ``vz``,
    ``Bx``, ``By``, ``Bz``, ``psi``, ``alpha``, ``alpha_B``; the time is ``params['time']``
    (0 if absent).  ``ndim`` defaults to the number of position columns present.  The
    rows with ``ghost`` True (``to_sarracen``'s periodic images) are left out.
    Missing fields raise ValueError naming them.
    """
    columns = set(map(str, sdf.columns))
    if "ghost" in columns:
        sdf = sdf[~np.asarray(sdf["ghost"], dtype=bool)]
    params = dict(getattr(sdf, "params", None) or {})
    if ndim is None:
        ndim = 3 if "z" in columns else 2 if "y" in columns else 1
    if ndim not in (1, 2, 3):
        raise ValueError(f"from_sarracen: ndim={ndim!r}; allowed 1, 2 or 3")
    need = list(_AXES[:ndim]) + ["h"]
    missing = [k for k in need if k not in columns]
    if missing:
        raise ValueError(f"from_sarracen: the data frame has no column(s) {missing} (columns: {sorted(columns)})")

    def col(name):
        return np.asarray(sdf[name], dtype=np.float64)

    n = len(sdf)
    if "m" in columns or "mass" in columns:
        m = col("m" if "m" in columns else "mass")
    elif "mass" in params:
        m = np.full(n, float(params["mass"]))
    else:
        raise ValueError("from_sarracen: no masses: need a column 'm' or 'mass', or params['mass']")
    if "u" in columns:
        u_arr = col("u")
    elif u is not None:
        u_arr = u
    else:
        raise ValueError("from_sarracen: the data frame has no column 'u' (specific internal energy); "
                         "pass u= (a scalar or an array) to supply it")
    zeros = np.zeros(n)

    def opt(name):
        return col(name) if name in columns else zeros

    x = np.stack([col(ax) for ax in _AXES[:ndim]], axis=1)
    v = np.stack([opt(f"v{ax}") for ax in _AXES], axis=1)
    B = np.stack([opt(f"B{ax}") for ax in _AXES], axis=1)
    return make_state(x, v, m, u_arr, col("h"), alpha=opt("alpha"), B=B, psi=opt("psi"),
                      time=float(params.get("time", 0.0)), alpha_B=opt("alpha_B"))


def read_phantom(path, ndim: int | None = None, u=None) -> State:
    """Initial conditions from a Phantom dump, read by ``sarracen.read_phantom``: the gas
    particles (sink particles are left out; they have no counterpart here) as a State,
    with the fields ``from_sarracen`` finds (Phantom writes x, y, z, h, vx…, u, Bx…, psi,
    alpha and the mass in the header's massoftype).  Phantom dumps are 3D: pass
    ``ndim=2`` (or 1) to keep only the first coordinates of a planar problem."""
    sarracen = _sarracen()
    from pathlib import Path

    if not Path(path).exists():
        raise FileNotFoundError(f"read_phantom: {path} does not exist")
    frames = sarracen.read_phantom(str(path), separate_types="sinks")
    sdf = frames[0] if isinstance(frames, list) else frames
    if ndim is not None and ndim < 3:
        sdf = sdf.drop(columns=[ax for ax in _AXES[ndim:] if ax in sdf.columns])
    return from_sarracen(sdf, ndim=ndim, u=u)
