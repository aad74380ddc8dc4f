r"""The distributed equivalent control (the paper's eq 21, derived for relative degree 1).

Derivation. Follower i has the chain of :mod:`mowr_jax.models.base`; write w_i for the rate of
its top derivative, d/dt x_i[rho-1] = F(x_i) + G(x_i) u_i + d_i. Its neighbourhood error (eq 8)
e_i = sum_j a_ij (x_j - x_i) + b_i (x_0 - x_i), shape (rho, C), and the sliding variable

    z_i = sum_l cs_l e_i[l],   cs_{rho-1} = 1   (z_i = e_i for rho = 1, the paper's Z = H^)

have, with D_i = sum_j a_ij + b_i and r = d/dt x_0[rho-1] the leader's input (eq 4),

    dz_i/dt = S_i + sum_j a_ij w_j + b_i r - D_i w_i,     S_i = sum_{l < rho-1} cs_l e_i[l+1].

So z_i has relative degree 1 in u_i. Asking for dz_i/dt = v_i (the reaching law's output) and
solving for w_i gives the desired rate

    w_i = (sum_j a_ij w_j + b_i r + S_i - v_i) / D_i,

and the nominal model turns it into an input, u_i = G^+(x_i) (w_i - F^(x_i)) (G G^+ = I). This is
eq 21 made consistent: the paper's delta' H / (L' lambda) term is S_i (zero for rho = 1), its
"f + d - r" becomes the cancellation of the *nominal* drift F^ (d is unknown to the controller)
plus the leader feed-forward b_i r, and 1/g becomes the right inverse G^+.

Distributed and causal: follower i uses its own state (or estimate), its in-neighbours' states and
the rates w_j they broadcast at the previous sample, and the leader's state and r only if
b_i > 0. With neighbour rates delayed by one sample, the stacked iteration
D w_k = A w_{k-1} + ... converges because rho(D^-1 A) < 1 whenever L + B is a nonsingular
M-matrix (every follower reachable from the leader). On the true plant the mismatch
(F - F^, G - G^, d and the neighbours' rate errors) enters dz_i/dt as the matched perturbation
p_i that the reaching law must dominate: dz_i/dt = v_i + p_i.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._lanes import lead_sum
from ..graph import Topology
from ..models.base import AbstractAgentModel


def sliding_variable(error: Float[Array, "N rho C"], cs: Float[Array, " rho"]):
    """(z, S): z_i = sum_l cs_l e_i[l] and the surface drift S_i = sum_{l<rho-1} cs_l e_i[l+1]."""
    rho = error.shape[1]
    z = lead_sum(cs[:, None] * error, (1,))
    if rho == 1:
        return z, jnp.zeros_like(z)
    s = lead_sum(cs[:-1, None] * error[:, 1:], (1,))
    return z, s


def desired_rate(topology: Topology, w_prev: Float[Array, "N C"], r: Float[Array, " C"],
                 surface_drift: Float[Array, "N C"], v: Float[Array, "N C"],
                 feedforward: Float[Array, "N C"] | None = None) -> Float[Array, "N C"]:
    """w_i = (sum_j a_ij w_j^prev + b_i r + S_i - v_i) / D_i for every follower.

    ``feedforward``, if given, is sum_j a_ij w_j^prev + b_i r as delivered over delayed links
    (``Inbox.rate_feedforward``); otherwise it is computed from ``w_prev`` and ``r``.
    With link dropout a follower may hear no one in a sample (D_i = 0): it then has no new
    information and holds its previous rate, w_i = w_i^prev."""
    if feedforward is None:
        feedforward = topology.neighbour_sum(w_prev) + topology.pinning[:, None] * r[None, :]
    num = feedforward + surface_drift - v
    if not topology.drops:
        return num / topology.degrees()[:, None]
    degree = topology.degrees()[:, None]
    heard = degree > 0
    return jnp.where(heard, num / jnp.where(heard, degree, 1.0), w_prev)


def control_input(nominal: AbstractAgentModel, xi: Float[Array, "N rho C"],
                  w: Float[Array, "N C"]) -> Float[Array, "N M"]:
    """u_i = G^+(xi_i) (w_i - F^(xi_i)), clipped to the actuator limit."""
    def one(x, wi):
        return nominal.right_inverse(x, wi - nominal.drift(x))

    u = jax.vmap(one)(xi, w)
    return jnp.clip(u, -nominal.u_max, nominal.u_max)
