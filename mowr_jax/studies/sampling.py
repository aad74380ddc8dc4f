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
import jax.numpy as jnp
import numpy as np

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


class _Withheld:
    """What a factor with ``uses_controller = False`` sees as ``team.controller``: a pytree node
    without leaves (so the compiled draws do not depend on the controller's structure) that
    refuses to be read."""

    def __getattr__(self, name):
        raise AttributeError(
            f"team.controller is withheld from the random factors' program: a factor with "
            f"uses_controller = False read it (.{name}); set uses_controller = True on its "
            f"class (studies/factors.py)")


WITHHELD = _Withheld()
jax.tree_util.register_pytree_node(_Withheld, lambda w: ((), None), lambda aux, leaves: WITHHELD)


DRAW_BLOCK = 64
"""Runs per call of the compiled draws. Every chunk is drawn in blocks of exactly this many
runs (the last one padded with copies of its last key), so a run's draws come from the same
program whatever the chunk: XLA chooses the order of a reduction (a mean over a team's
followers, a factor's own sums) by the array's shape, and a vmap over the chunk itself gave a
run other last bits in a chunk of another size."""


@eqx.filter_jit
def _perturb_block(team: Team, run_keys, factors: tuple):
    return jax.vmap(lambda k: perturb(team, k, factors))(run_keys)


def _perturb_batch(team: Team, run_keys, factors: tuple):
    """:func:`_perturb_block` over blocks of DRAW_BLOCK keys, joined on the host (no program
    per chunk size) and put back on the default device."""
    typed = jax.dtypes.issubdtype(jnp.asarray(run_keys).dtype, jax.dtypes.prng_key)
    raw = np.asarray(jax.device_get(jax.random.key_data(run_keys) if typed else run_keys))
    n = raw.shape[0]
    if n == 0:
        raise ValueError("perturb_batch: no run keys (a chunk of 0 runs)")
    blocks = []
    for start in range(0, n, DRAW_BLOCK):
        idx = np.minimum(np.arange(start, start + DRAW_BLOCK), n - 1)
        keys = jax.random.wrap_key_data(raw[idx], impl=jax.random.key_impl(run_keys)) \
            if typed else raw[idx]
        blocks.append(jax.device_get(_perturb_block(team, keys, factors)))
    return jax.device_put(jax.tree_util.tree_map(
        lambda *parts: np.concatenate(parts)[:n], *blocks))


def perturb_batch(team: Team, run_keys, factors: tuple):
    """vmap of :func:`perturb` over a chunk of run keys; (batch of teams, recorded arrays).
    Compiled once per team structure (the factors are static) for blocks of DRAW_BLOCK runs,
    so a run's draws are the same bits in a chunk of any size. When no factor uses the
    controller (``AbstractRandomFactor.uses_controller``) the program is compiled without it,
    once for every controller, and the batch gets the base team's controller: the same arrays
    as if it had gone through (a factor that does not change a value returns it)."""
    if any(f.uses_controller for f in factors):
        return _perturb_batch(team, run_keys, factors)
    bare = eqx.tree_at(lambda t: t.controller, team, WITHHELD)
    batch, recorded = _perturb_batch(bare, run_keys, factors)
    if batch.controller is not WITHHELD:
        raise RuntimeError(f"a random factor with uses_controller = False replaced "
                           f"team.controller ({[type(f).__name__ for f in factors]})")
    n = run_keys.shape[0]
    controller = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)),
                                        team.controller)
    return eqx.tree_at(lambda t: t.controller, batch, controller,
                       is_leaf=lambda x: x is WITHHELD), recorded
