"""The simulation domain: an axis-aligned box, periodic or open along each axis.

Positions have ``ndim`` components.  Along a periodic axis the separation of two
particles is the minimum image, ``dx - L round(dx / L)``; along an open axis it is
the plain difference (particles may leave ``[lo, hi]``; nothing is clipped).
"""
from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class Box:
    """Axis-aligned box ``[lo, hi]`` with a periodic flag per axis.

    Frozen and hashable: it is part of the static configuration of a scene.
    """

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    periodic: tuple[bool, ...]

    def __post_init__(self):
        lo = tuple(float(v) for v in np.atleast_1d(self.lo))
        hi = tuple(float(v) for v in np.atleast_1d(self.hi))
        per = np.atleast_1d(self.periodic)
        if per.size == 1 and len(lo) > 1:
            per = np.repeat(per, len(lo))
        per = tuple(bool(p) for p in per)
        if not 1 <= len(lo) <= 3:
            raise ValueError(f"Box: lo has {len(lo)} components; allowed 1, 2 or 3")
        if len(hi) != len(lo) or len(per) != len(lo):
            raise ValueError(
                f"Box: lo ({len(lo)}), hi ({len(hi)}) and periodic ({len(per)}) "
                "must have the same number of components"
            )
        for k, (a, b) in enumerate(zip(lo, hi)):
            if not (np.isfinite(a) and np.isfinite(b) and b > a):
                raise ValueError(f"Box: axis {k} has lo={a}, hi={b}; need finite lo < hi")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "periodic", per)

    @property
    def ndim(self) -> int:
        return len(self.lo)

    @property
    def size(self) -> tuple[float, ...]:
        return tuple(b - a for a, b in zip(self.lo, self.hi))

    @property
    def volume(self) -> float:
        return float(np.prod(self.size))

    def minimum_image(self, dx):
        """Separation vectors ``dx`` (..., ndim) mapped to the minimum image."""
        L = jnp.asarray(self.size, dtype=dx.dtype)
        per = jnp.asarray(self.periodic)
        return jnp.where(per, dx - L * jnp.round(dx / L), dx)

    def images(self, x, reach):
        """Periodic images of the points ``x`` (numpy, (N, ndim)) that fall within ``reach``
        (a length) of the box: along each periodic axis in turn, copies shifted by the
        multiples of the box length that land in ``[lo - reach, hi + reach)``, so that
        corners are covered.  Returns ``(positions (M, ndim), index (M,))``: image ``m``
        is a copy of point ``index[m]``.  No images along open axes; ``reach`` = 0: none."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.ndim:
            raise ValueError(f"Box.images: x has shape {x.shape}; expected (N, {self.ndim})")
        reach = float(reach)
        if not np.isfinite(reach) or reach < 0:
            raise ValueError(f"Box.images: reach={reach!r}; need a finite length >= 0")
        pos, index = x, np.arange(len(x))
        new_pos, new_index = [np.empty((0, self.ndim))], [np.empty(0, dtype=index.dtype)]
        for k in range(self.ndim):
            if not self.periodic[k] or reach == 0:
                continue
            L = self.hi[k] - self.lo[k]
            every = np.concatenate([pos] + new_pos[1:]), np.concatenate([index] + new_index[1:])
            for s in range(1, int(np.ceil(reach / L)) + 1):
                for shift in (s * L, -s * L):
                    moved = every[0][:, k] + shift
                    sel = (moved >= self.lo[k] - reach) & (moved < self.hi[k] + reach)
                    p = every[0][sel].copy()
                    p[:, k] = moved[sel]
                    new_pos.append(p)
                    new_index.append(every[1][sel])
        return np.concatenate(new_pos), np.concatenate(new_index)

    def wrap(self, x):
        """Positions (..., ndim) mapped back into ``[lo, hi)`` along periodic axes."""
        lo = jnp.asarray(self.lo, dtype=x.dtype)
        L = jnp.asarray(self.size, dtype=x.dtype)
        per = jnp.asarray(self.periodic)
        return jnp.where(per, lo + jnp.mod(x - lo, L), x)
