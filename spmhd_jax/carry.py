"""What a run carries from step to step, and how a step reports a failed check.

``Carry``: the state, its derived quantities and rates, the next Δt, the neighbour
list, a ``Status`` and the step counters (``integrate.step`` maps one to the next).
``Status``: the first failed check of a step (``integrate.step``), with the step, the
time of the last good state, the offending particle (its ``State.id``) and value;
``code`` is one of the codes below, ``STATUS_MESSAGES`` names them.  ``SimulationError``: how the Python driver
(``driver.run``) stops on a failed check, with the last good state.
"""
from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .neighbours import NeighbourList
from .ordering import id_order, permute
from .rates import Fluid, Rates
from .state import State

(OK, NONFINITE, DT_COLLAPSE, NEGATIVE, H_NOT_CONVERGED, NEIGHBOUR_OVERFLOW, NEIGHBOUR_STALE,
 H_EXCEEDS_BOX, DIVB_RUNAWAY) = range(9)
STATUS_MESSAGES = {
    OK: "ok",
    NONFINITE: "non-finite value in x, v, u, h, B, psi or a rate",
    DT_COLLAPSE: "time step fell below dt_min",
    NEGATIVE: "negative internal energy u or density",
    H_NOT_CONVERGED: "smoothing-length iteration did not converge (Config.h_max_iter)",
    NEIGHBOUR_OVERFLOW: "neighbour list overflow (more neighbours than its row or kernel-support capacity; value: the excess)",
    NEIGHBOUR_STALE: "h grew beyond what the neighbour list covers within one step "
                     "(raise Config.h_margin or Config.neighbour_skin)",
    H_EXCEEDS_BOX: "smoothing length too large for the periodic box: a new neighbour list "
                   "cannot be built (the search radius reached half a box length; value: max h)",
    DIVB_RUNAWAY: "mean divergence error h|div B|/|B| (weighted by |B|²) exceeded divb_limit (value: the mean; "
                  "turn on cleaning, raise Params.overclean, or raise the resolution)",
}


class Status(eqx.Module):
    code: jnp.ndarray      # int32, one of the codes above
    step: jnp.ndarray      # step index at which it happened
    time: jnp.ndarray      # simulated time of the last good state
    particle: jnp.ndarray  # offending particle's State.id (-1 if not particle-specific)
    value: jnp.ndarray     # offending value (quantity named by the code)

    @property
    def message(self) -> str:
        code = int(self.code)
        return (f"{STATUS_MESSAGES[code]} at step {int(self.step)}, t = {float(self.time):.6g}, "
                f"particle {int(self.particle)}, value {float(self.value):.6g}")


def make_status(code, step, time, particle=-1, value=0.0) -> Status:
    """A Status with the standard dtypes (int32 code, step and particle; float64 value;
    ``time`` in its own precision).  Traceable."""
    return Status(code=jnp.asarray(code, jnp.int32), step=jnp.asarray(step, jnp.int32),
                  time=jnp.asarray(time), particle=jnp.asarray(particle, jnp.int32),
                  value=jnp.asarray(value, jnp.float64))


class Carry(eqx.Module):
    """Everything one step needs: the state, its derived quantities and rates."""

    state: State
    fluid: Fluid
    rates: Rates
    dt: jnp.ndarray         # next time step
    nl: NeighbourList
    status: Status
    n_steps: jnp.ndarray    # steps taken
    n_builds: jnp.ndarray   # neighbour-list rebuilds inside the scan
    # super-time-stepping sub-steps taken (0 without STS; not in snapshots: a restart counts from 0)
    n_sts: jnp.ndarray = eqx.field(default_factory=lambda: jnp.asarray(0, jnp.int32))

    def permuted(self, perm) -> Carry:
        """The same carry with the particles relabelled, particle i being old particle
        perm[i] (``ordering.permute``): the state, its derived quantities and rates, and
        the neighbour list (``NeighbourList.permuted``: the same pairs).  A step from it
        gives the step from this carry, relabelled, up to the order of the sums.
        Traceable."""
        return dataclasses.replace(self, state=permute(self.state, perm), fluid=permute(self.fluid, perm),
                                   rates=permute(self.rates, perm), nl=self.nl.permuted(perm))

    def in_id_order(self) -> Carry:
        """The carry with its particles in the order of their ids (``State.id``): how
        ``driver.run`` and ``integrate.run_steps`` return it.  Traceable."""
        return self.permuted(id_order(self.state.id))


_in_id_order = jax.jit(lambda x: x.in_id_order())


def ordered(x):
    """``x.in_id_order()`` of a Carry or a State, outside a trace: ``x`` itself where its
    ids already increase (no program runs: the particles were never reordered), else
    one compiled program for the whole permutation."""
    if jax.process_count() == 1:
        ids = np.asarray(x.state.id if isinstance(x, Carry) else x.id)
        if np.all(ids[1:] > ids[:-1]):
            return x
    return _in_id_order(x)


class SimulationError(RuntimeError):
    """A run stopped on a failed check; ``last_good`` holds the last good state."""

    def __init__(self, status: Status, last_good: State, snapshot: str | None = None):
        msg = status.message + (f"; last good state written to {snapshot}" if snapshot else "")
        super().__init__(msg)
        self.status = status
        self.last_good = last_good
        self.snapshot = snapshot
