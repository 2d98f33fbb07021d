"""The pair-term interface: how a physics term takes part in the one fused rates loop.

``rates.compute_rates`` evaluates every enabled term in ONE pass over the neighbour
slots (``operators.pair_sums``).  A term is a class with

    enabled(config)            static: is the term compiled for this Config?
    prepare(inputs) -> dict    per-particle values the term brings, full arrays with N
                               as their last axis (any extra neighbour pass it needs,
                               e.g. the current density of non-ideal MHD, runs here);
                               the loop hands them to ``pair`` as ``ctx.a[key]`` (the
                               block's) and ``ctx.b[key]`` (the neighbours')
    init(inputs) -> dict       its sums' start values (last axis N), zero or not
    maxima(inputs) -> dict     its running maxima's start values (last axis N)
    pair(acc, ctx)             adds its pair's terms into ``acc``, the slot's terms of
                               every sum (a dict it updates in place; it may add to
                               another term's sum, e.g. every force adds to ``"dv"``)
    peak(ctx) -> dict          its pair's candidates for its maxima
    finish(acc, inputs, out)   turns the sums and maxima into rates on ``out``
                               (``RatesInProgress``)

``pair`` and ``peak`` read the pair only through ``ctx``: its a-side and b-side values,
its geometry and ``ctx.params``, never arrays or parameters kept on ``self`` (only
static choices).  So the loop is a function of its explicit inputs, and the same code
evaluated with the sides swapped is the pair (b, a): the reverse-mode derivative of the
loop is then a gather pass over the same rows (``operators.pair_sums``,
``Config.adjoint``).

Terms are instantiated afresh for every trace of ``compute_rates``, in the order of
``rates.TERMS``: ``pair`` is called in that order for each slot and ``finish`` in that
order after the loop, so a term may read what an earlier term's ``finish`` wrote (the
viscosity switch reads ∇·v; cleaning reads ∇·B).  The composition is resolved while
tracing: XLA sees one loop body, and a value several terms gather (m_b, ρ_b, ...) is
gathered once, in ``PairContext``.

Sign conventions (``operators``): ``dx = x_a - x_b``, ``r̂ = dx/r``,
``∇_a W_ab(h) = r̂_ab F_ab(h)`` with ``F = ∂W/∂r`` (≤ 0).
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, NamedTuple, Optional

import jax.numpy as jnp

from ..operators import Neighbour, dot


class RateInputs(NamedTuple):
    """Everything the terms see outside the loop: the (predicted) evolved values, the
    particles, the neighbour rows and the derived quantities at the solved density."""

    v: jnp.ndarray           # (N, 3)
    u: jnp.ndarray           # (N,)
    alpha: jnp.ndarray       # (N,) artificial-viscosity α
    alpha_B: jnp.ndarray     # (N,) artificial-resistivity α_B (the evolved one of Price & Monaghan 2005)
    psi: jnp.ndarray         # (N,) ψ/c_h
    potential: Optional[jnp.ndarray]   # (N, 3) magnetic potentials, or None
    m: jnp.ndarray           # (N,)
    x: jnp.ndarray           # (N, d)
    nl_idx: jnp.ndarray      # (N, K) neighbour rows
    length: Optional[jnp.ndarray]      # (N,) row prefixes the passes visit, or None
    fluid: Any               # rates.Fluid
    config: Any              # config.Config
    params: Any              # config.Params

    @property
    def ndim(self) -> int:
        return self.config.ndim

    def zeros(self, *lead) -> jnp.ndarray:
        """Zeros of shape (*lead, N) in the particles' precision."""
        return jnp.zeros(tuple(lead) + self.m.shape, self.m.dtype)


class PairContext(NamedTuple):
    """What several terms share at one neighbour slot, computed once per slot.

    a-side values are the block's (``a``), b-side values the neighbours' (``b``), both
    dicts of the shared and prepared per-particle values.  ``ca``, ``cb``
    are F(h_a)/(Ω_a ρ_a²), F(h_b)/(Ω_b ρ_b²); ``ca_f``, ``cb_f`` the same factors of the
    momentum and matching energy terms, which the geometric density average (Wissing &
    Shen 2020) turns into F/(Ω ρ_a ρ_b).  The magnetic entries are None without MHD.
    """

    nb: Neighbour
    a: dict                   # the a-side values (shared and prepared), cut to the block
    b: dict                   # the same values of the neighbours at this slot
    m_b: jnp.ndarray
    h_a: jnp.ndarray
    h_b: jnp.ndarray
    rho_a: jnp.ndarray
    rho_b: jnp.ndarray
    om_a: jnp.ndarray
    om_b: jnp.ndarray
    P_a: jnp.ndarray
    P_b: jnp.ndarray
    vf_a: jnp.ndarray         # fast (magnetosonic) speeds
    vf_b: jnp.ndarray
    F_a: jnp.ndarray          # ∂W/∂r at h_a and h_b
    F_b: jnp.ndarray
    ca: jnp.ndarray
    cb: jnp.ndarray
    ca_f: jnp.ndarray
    cb_f: jnp.ndarray
    v_ab: jnp.ndarray         # (3, N) v_a - v_b
    vdotr: jnp.ndarray        # v_ab·r̂_ab
    B_a: Optional[jnp.ndarray] = None    # (3, N)
    B_b: Optional[jnp.ndarray] = None
    B_ab: Optional[jnp.ndarray] = None
    Bdr_a: Optional[jnp.ndarray] = None  # B_a·r̂_ab
    Bdr_b: Optional[jnp.ndarray] = None
    params: Any = None        # config.Params

    def swapped(self) -> "PairContext":
        """The context of the pair (b, a) from this one's values: the sides exchanged,
        r̂, v_ab, B_ab and B·r̂ negated (v·r̂ is unchanged); ``nb.j`` is left as it is
        (the terms do not read it)."""
        nb = self.nb
        magnetic = {}
        if self.B_a is not None:
            magnetic = dict(B_a=self.B_b, B_b=self.B_a, B_ab=-self.B_ab, Bdr_a=-self.Bdr_b, Bdr_b=-self.Bdr_a)
        return PairContext(nb=Neighbour(j=nb.j, valid=nb.valid, dx=-nb.dx, r=nb.r, rhat=-nb.rhat), a=self.b, b=self.a,
                           m_b=self.a["m"], h_a=self.h_b, h_b=self.h_a, rho_a=self.rho_b, rho_b=self.rho_a,
                           om_a=self.om_b, om_b=self.om_a, P_a=self.P_b, P_b=self.P_a, vf_a=self.vf_b, vf_b=self.vf_a,
                           F_a=self.F_b, F_b=self.F_a, ca=self.cb, cb=self.ca, ca_f=self.cb_f, cb_f=self.ca_f,
                           v_ab=-self.v_ab, vdotr=self.vdotr, params=self.params, **magnetic)


# the per-particle values every context needs (keys of ``shared_fields``)
SHARED_KEYS = ("h", "rho", "om", "P", "vf", "v", "B", "m")


def shared_fields(inputs: RateInputs) -> dict:
    """The per-particle values ``pair_context`` reads on either side (component-major
    vectors); B only with MHD."""
    f = inputs.fluid
    a = dict(h=f.h, rho=f.rho, om=f.omega, P=f.P, vf=f.vfast, v=inputs.v.T, m=inputs.m)
    if inputs.config.mhd:
        a["B"] = f.B.T
    return a


def pair_context(nb: Neighbour, a: dict, b: dict, config) -> PairContext:
    """The shared quantities of one slot (``nb``) from the a-side values ``a`` (the
    block's) and the b-side values ``b`` (its neighbours'); ``params`` is set by the
    caller (``rates.compute_rates``)."""
    d, kernel = config.ndim, config.kernel_fn
    h_a, rho_a, om_a = a["h"], a["rho"], a["om"]
    rho_b, om_b = b["rho"], b["om"]
    F_a = kernel.dw_dr(nb.r, h_a, d)
    F_b = kernel.dw_dr(nb.r, b["h"], d)
    ca = F_a / (om_a * rho_a * rho_a)
    cb = F_b / (om_b * rho_b * rho_b)
    if config.gradient_form == "geometric":
        ca_f, cb_f = F_a / (om_a * rho_a * rho_b), F_b / (om_b * rho_a * rho_b)
    else:
        ca_f, cb_f = ca, cb
    v_ab = a["v"] - b["v"]
    magnetic = {}
    if config.mhd:
        B_a, B_b = a["B"], b["B"]
        magnetic = dict(B_a=B_a, B_b=B_b, B_ab=B_a - B_b, Bdr_a=dot(B_a[:d], nb.rhat), Bdr_b=dot(B_b[:d], nb.rhat))
    return PairContext(nb=nb, a=a, b=b, m_b=b["m"], h_a=h_a, h_b=b["h"], rho_a=rho_a, rho_b=rho_b,
                       om_a=om_a, om_b=om_b, P_a=a["P"], P_b=b["P"], vf_a=a["vf"], vf_b=b["vf"],
                       F_a=F_a, F_b=F_b, ca=ca, cb=cb, ca_f=ca_f, cb_f=cb_f, v_ab=v_ab,
                       vdotr=dot(v_ab[:d], nb.rhat), **magnetic)


class RatesInProgress:
    """The rates as the terms' ``finish`` methods build them (``rates.Rates`` at the end).

    ``dB`` collects contributions to the physical dB/dt, (N, 3) each, in the order the
    terms add them; the induction term converts them to the evolved variable.  Every
    other attribute is the ``rates.Rates`` field of the same name, None until a term sets
    it (unset ones become zeros).
    """

    FIELDS = ("dvdt", "dudt", "dalphadt", "dalphaBdt", "dwdt", "dpsidt", "divv", "divB", "divB_sym", "vsig",
              "alphaB")

    def __init__(self):
        for name in self.FIELDS:
            setattr(self, name, None)
        self.dB = []


class PairTerm(ABC):
    """Base of the pair terms (module docstring); by default a term prepares nothing,
    accumulates nothing and writes no rate, so a term defines only what it does."""

    @staticmethod
    @abstractmethod
    def enabled(config) -> bool:
        """True when ``config`` compiles the term."""

    def prepare(self, inputs: RateInputs) -> dict:
        return {}

    def init(self, inputs: RateInputs) -> dict:
        return {}

    def maxima(self, inputs: RateInputs) -> dict:
        return {}

    def pair(self, acc: dict, ctx: PairContext) -> None:
        pass

    def peak(self, ctx: PairContext) -> dict:
        return {}

    def finish(self, acc: dict, inputs: RateInputs, out: RatesInProgress) -> None:
        pass
