r"""``linear_consensus``: the linear leader-following consensus protocol (Olfati-Saber & Murray
2004; Ren & Beard 2008, ch. 2-4), a smooth baseline without sliding modes.

Per follower i and channel, with the neighbourhood error of this sample's graph
e_i = sum_j a_ij (xi_j - xi_i) + b_i (x_0 - xi_i) (rho, C) and the team's surface coefficients
cs (cs[rho-1] = 1; binomial by default):

    z_i = sum_l cs_l e_i[l]                 (z_i = e_i for rho = 1)
    w_i = k z_i                             commanded top-derivative rate [state/s^rho]
    u_i = G^+(xi_i) (w_i - F^(xi_i))        through the nominal model, clipped to u_max

so on the nominal model d/dt x_i[rho-1] = k sum_l cs_l e_i[l]: the per-derivative gains
k_l = k cs_l of the standard high-order law (Ren, Moore & Chen 2007). ``k`` [1/s] is an array
leaf: scalar, per channel (C,) or per follower and channel (N, C).

Theory (constant leader, nominal plant, continuous time). rho = 1: the stacked error
delta = x - 1 x_0 obeys d delta/dt = -k (L + B) delta, so consensus is exponential for every
k > 0 when every follower is reachable from the leader (the eigenvalues lambda of L + B have
Re lambda > 0), at the rate k min Re lambda (tests/test_linear_consensus.py checks it). rho = 2
with cs = (1, 1): the characteristic polynomial s^2 + k lambda s + k lambda per eigenvalue is
Hurwitz for every real lambda > 0 (symmetric graphs); complex lambda need k large enough (Ren &
Atkins 2007). rho >= 3: conditional (for cs = (1, 2, 1), k lambda > 1/2 for real lambda); check
the eigenvalues. Sampled at Ts the loop needs Ts k |lambda| < 2 (Euler on the error dynamics).

Unlike the equivalent-control laws, the leader's input r and the neighbours' broadcast rates
are not used (w_i is still broadcast, unused by the receivers): a moving leader leaves a
tracking lag ~ |r| / (k lambda), and a matched perturbation p is attenuated, not rejected
(ultimate error ~ |p| / (k lambda)). With link dropout a follower that hears no one has e_i = 0,
hence w_i = 0: it holds its top derivative (cancelling the nominal drift), the natural reading of
"no information, no correction"; the equivalent-control laws instead hold their rate w_i.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .._checks import check_nonnegative
from .equivalent import control_input, sliding_variable
from .protocol import AbstractProtocol, Outbox


class LinearConsensus(AbstractProtocol):
    """w_i = k z_i, u_i = G^+(xi_i)(w_i - F^(xi_i)); no internal state."""

    name = "linear_consensus"
    link_aware = True
    gain_names = ("k",)
    colour = "tab:purple"
    k: Array

    def __init__(self, k: ArrayLike = 1.0):
        self.k = jnp.asarray(k, dtype=float)

    def __check_init__(self):
        check_nonnegative("linear_consensus.k", self.k)

    @classmethod
    def design_gains(cls, *, C, p):
        """k = 5 C / |p|: a closed-loop bandwidth five times the perturbation's characteristic
        frequency C / |p| (omega for p = A sin(omega t)), so the perturbation is attenuated to
        ~ |p| / k = |p|^2 / (5 C). A linear law cannot reject it; this only sizes the bandwidth."""
        return {"k": 5.0 * C / p}

    def sufficient_conditions(self, *, C, p):
        return {}  # exponential, not finite-time: no condition in C and |p| (see the docstring)

    def initial_state(self, inbox):
        return ()

    def step(self, state, inbox, nominal, Ts, k):
        z, _ = sliding_variable(inbox.neighbourhood_error(), inbox.surface)
        w = self.k * z
        return Outbox(u=control_input(nominal, inbox.xi, w), w=w, z=z), state
