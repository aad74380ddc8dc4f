"""Per-run random draws: a cell's base team changed by the cell's random factors.

Every draw comes from the run's key ``fold_in(PRNGKey(seed), run_index)``, and each factor
draws from ``fold_in(run_key, key_id(factor.name))`` (:mod:`.factors`): a run's numbers depend
on its index alone, not on the chunk it is simulated in, the device count or the order, and
adding a factor does not change the draws of the others. The function is written for one run
and vmapped over a chunk of run keys.
"""

from __future__ import annotations

import equinox as eqx
import jax

from ..engine.team import Team
from .factors import key_id


def perturb(team: Team, run_key, factors: tuple):
    """(team, recorded values) for one run; `team` is the cell's base team (unbatched),
    `factors` the cell's random factors in application order (Study.cell_factors)."""
    recorded = {}
    for factor in factors:
        team, columns = factor.sample(jax.random.fold_in(run_key, key_id(factor.name)), team)
        recorded.update(columns)
    for factor in factors:  # summaries of the final team (e.g. over a graph drawn later)
        recorded.update(factor.record_final(team))
    return team, recorded


@eqx.filter_jit
def perturb_batch(team: Team, run_keys, factors: tuple):
    """vmap of :func:`perturb` over a chunk of run keys; (batch of teams, recorded arrays).
    Compiled once per team structure and chunk size (the factors are static)."""
    return jax.vmap(lambda k: perturb(team, k, factors))(run_keys)
