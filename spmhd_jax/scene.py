"""A Scene bundles what a run needs: the initial State, the static Config and the Params."""
from __future__ import annotations

from dataclasses import dataclass, field

from .config import Config, Params
from .state import State, for_config, numbered


@dataclass(frozen=True)
class Scene:
    """``state`` is stored with only the optional fields ``config`` carries
    (``state.for_config``: a hydrodynamics scene holds no B, ψ or α_B) and with the
    particles' ids (``state.numbered``: 0..N-1 where the State has none)."""

    state: State
    config: Config
    params: Params
    meta: dict = field(default_factory=dict)  # setup name, its parameters, anything a plot needs

    def __post_init__(self):
        if self.state.ndim != self.config.ndim:
            raise ValueError(
                f"Scene: state has ndim={self.state.ndim} but config.box has ndim={self.config.ndim}"
            )
        if self.config.potential_field and self.state.potential is None:
            raise ValueError(f"Scene: Config.induction={self.config.induction!r} derives B from potentials "
                             "but the state has none (make_state(..., potential=...))")
        if not self.config.potential_field and self.state.potential is not None:
            raise ValueError(f"Scene: the state carries potentials but Config.induction={self.config.induction!r} "
                             "evolves B (choose 'euler_potentials' or 'vector_potential', or drop the potential)")
        object.__setattr__(self, "state", numbered(for_config(self.state, self.config)))

    def astype(self, dtype) -> "Scene":
        """The same scene with every floating-point leaf of the State and Params in
        ``dtype`` (e.g. jnp.float32; integer leaves unchanged)."""
        import jax
        import jax.numpy as jnp

        cast = lambda t: jax.tree.map(lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, t)
        return Scene(cast(self.state), self.config, cast(self.params), self.meta)
