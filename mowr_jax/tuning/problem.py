"""The compiled pieces of one tuning run: one study cell, one config, the gain space.

Works for any team builder: the cell's base team is built by the study's builder, the tunable
gains are its controller's (gains.gain_names), the training and validation teams are drawn from
the cell's random factors with the key schedule of the module docstring of tune.py.
"""

from __future__ import annotations

import math

from .cell import cell_problem, select_cell
from .gains import GainSpace, conditions, gain_names, gain_values
from .objective import combine, smooth_terms
from .settings import TuneSettings


def checkpoint_block(n_steps: int) -> int:
    """The divisor of n_steps closest to sqrt(n_steps) (checkpoint block length)."""
    divisors = [d for d in range(1, n_steps + 1) if n_steps % d == 0]
    return min(divisors, key=lambda d: abs(d - math.sqrt(n_steps)))


class Problem:
    """Cell, base team, gain space, configs and batches of one tuning run."""

    def __init__(self, study, settings: TuneSettings):
        import equinox as eqx
        import jax
        import jax.numpy as jnp

        from ..engine.simulate import cast_floats
        from ..random_streams import root_key

        self.settings = s = settings
        cell = select_cell(study, s.controller, s.cell_filter())
        self.dtype = jnp.dtype(s.dtype)
        self.cell_problem = cp = cell_problem(study, cell, horizon=s.horizon,
                                              chunk_size=max(s.teams, 64), dtype=s.dtype)
        self.cell = cell
        team = cp.team
        self.space = GainSpace.of_team(team, s.controller, s.tune_observer)
        self.initial = {k: v * s.gain_scale for k, v in
                        gain_values(team.controller, self.space.names).items()}
        self.initial_observer = gain_values(team.observer, gain_names(team.observer))
        ctrl = team.controller
        for name, value in self.initial.items():  # the scaled initial gains in the base team
            ctrl = eqx.tree_at(lambda c, n=name: getattr(c, n), ctrl,
                               jnp.broadcast_to(jnp.asarray(value, float),
                                                jnp.shape(getattr(ctrl, name))))
        self.base = cast_floats(eqx.tree_at(lambda t: t.controller, team, ctrl), self.dtype)
        self.bounds = cp.bounds
        self.eps_consensus = study.eps_consensus
        self.cfg = cp.config
        self.factors = cp.factors
        root = root_key(s.seed)
        self.train_root, self.valid_root = jax.random.fold_in(root, 1), jax.random.fold_in(root, 2)

    @property
    def example(self):
        """The cell's ``example`` column (the paper's builders), else None."""
        return self.cell_problem.columns.get("example")

    def describe(self) -> str:
        return self.cell_problem.describe()

    def conditions(self, gains: dict) -> dict:
        """Which known sufficient conditions the controller gains meet (label -> bool)."""
        return conditions(self.base.controller, {k: gains[k] for k in self.space.names},
                          self.bounds)

    def initial_all(self) -> dict:
        """Initial gains under the GainSpace names (observer gains prefixed)."""
        out = dict(self.initial)
        for name in self.space.observer_names:
            out[f"observer_{name}"] = float(self.initial_observer[name])
        return out

    # -- batches
    def batch(self, root, i: int | None, n: int):
        import jax
        import jax.numpy as jnp

        from ..studies.sampling import perturb_batch

        key = root if i is None else jax.random.fold_in(root, i)
        keys = jax.vmap(lambda j: jax.random.fold_in(key, j))(jnp.arange(n))
        teams, _ = perturb_batch(self.base, keys, self.factors)
        return teams

    # -- gains into a batch
    def apply(self, teams, theta, eps):
        """Teams with the gains of theta (and tanh(s/eps) switching if eps is not None)."""
        import equinox as eqx
        import jax.numpy as jnp

        from ..switching import Tanh

        n = teams.seeds.shape[0]
        gains = self.space.from_theta(theta)
        for name in self.space.names:
            teams = eqx.tree_at(lambda t, m=name: getattr(t.controller, m), teams,
                                _per_team(gains[name], getattr(teams.controller, name), n,
                                          teams.x0.dtype))
        for name in self.space.observer_names:
            teams = eqx.tree_at(lambda t, m=name: getattr(t.observer, m), teams,
                                _per_team(gains[f"observer_{name}"], getattr(teams.observer, name),
                                          n, teams.x0.dtype))
        if eps is not None:
            width = jnp.broadcast_to(jnp.asarray(eps, teams.x0.dtype), (n,))
            for part in ("controller", "observer"):
                if hasattr(getattr(teams, part), "switching"):
                    teams = eqx.tree_at(lambda t, p=part: getattr(t, p).switching, teams,
                                        Tanh(width))
        return teams

    def metrics(self, teams, cfg, layout=None):
        from ..engine import simulate_chunk

        metrics, status, _ = simulate_chunk(teams, cfg, layout=layout)
        return metrics, status

    def layout(self, teams, previous=None):
        """The swarm graph layout for a concrete batch (engine.simulate.layout_for; None
        outside the swarm layout): a static argument of the gradient functions."""
        from ..engine.simulate import layout_for

        return layout_for(teams, self.cfg, previous)

    def make_loss(self, cfg, norms, layout=None):
        weights = self.settings.weights

        def loss(theta, eps, teams):
            metrics, _ = self.metrics(self.apply(teams, theta, eps), cfg, layout)
            terms = smooth_terms(metrics, self.eps_consensus)
            return combine(terms, norms, weights), terms

        return loss

    def gradient_fns(self, norms):
        """{'reverse': f, 'forward': f}, each jitted (theta, eps, teams, layout=None) -> (J,
        terms, grad); ``layout`` (static) from :meth:`layout` of the batch."""
        import functools

        import jax
        import jax.numpy as jnp

        from ..engine.simulate import in_swarm_layout
        from ..xla_flags import reverse_mode_options

        rev_cfg = self.cfg.replace(checkpoint_every=checkpoint_block(self.cfg.n_steps))

        def reverse_program(theta, eps, teams, layout=None):
            rev_loss = self.make_loss(rev_cfg, norms, layout)
            (value, terms), grad = jax.value_and_grad(rev_loss, has_aux=True)(theta, eps, teams)
            return value, terms, grad

        compiled = {swarm: jax.jit(reverse_program, static_argnames=("layout",),
                                   compiler_options=reverse_mode_options(swarm))
                    for swarm in (False, True)}

        def reverse(theta, eps, teams, layout=None):
            swarm = in_swarm_layout(teams, rev_cfg)
            return compiled[swarm](theta, eps, teams, layout=layout)

        @functools.partial(jax.jit, static_argnames=("layout",))
        def forward(theta, eps, teams, layout=None):
            fwd_loss = self.make_loss(self.cfg, norms, layout)
            basis = jnp.eye(theta.shape[0], dtype=theta.dtype)
            f = lambda th: fwd_loss(th, eps, teams)
            (value, terms), (tangent, _) = jax.vmap(
                lambda v: jax.jvp(f, (theta,), (v,)), out_axes=((None, None), (0, 0)))(basis)
            return value, terms, tangent

        return {"reverse": reverse, "forward": forward}


def _per_team(value, like, n, dtype):
    """A tuned scalar gain broadcast to the batch leaf's shape (B,) or (B, ...)."""
    import jax.numpy as jnp

    return jnp.broadcast_to(value, (n,) + tuple(jnp.shape(like))[1:]).astype(dtype)
