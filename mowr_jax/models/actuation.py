"""Is a model fully actuated? The residual max |G(x) G^+(x) - I| of its right inverse.

Every controller turns a commanded top-derivative rate w (C,) into an input through the nominal
model's right inverse, u = G^+(x) (w - F^(x)) (docs/semantics.md step 7). That realises w only
if G(x) G^+(x) = I_C, i.e. the robot can produce every rate (rank G(x) = C, so M >= C). An
under-actuated model (M < C, or a singular configuration) silently gets a different rate, and
no sliding-mode or consensus argument applies. ``make_team`` refuses such teams with this check.

G G^+ maps a rate to a rate, so it is dimensionless and the residual is already relative.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .base import AbstractAgentModel


def actuation_matrix(model: AbstractAgentModel, x: Float[Array, "rho C"]) -> Float[Array, "C C"]:
    """G(x) G^+(x), built column by column as apply_input(x, right_inverse(x, e_c)) for the unit
    vectors e_c of the C channels (only the model's public methods: works for any model)."""
    eye = jnp.eye(model.n_channels, dtype=jnp.result_type(x, float))
    column = lambda e: model.apply_input(x, model.right_inverse(x, e))  # noqa: E731
    return jax.vmap(column, out_axes=1)(eye)


@functools.partial(jax.jit, static_argnames="per_agent")
def actuation_residuals(model: AbstractAgentModel, x: Float[Array, "K rho C"],
                        per_agent: bool = False) -> Float[Array, " K"]:
    """max |G(x_k) G^+(x_k) - I| for each of K states (one compiled call: cheap to repeat).
    ``per_agent``: the model's leaves carry a leading axis K too (one robot per state)."""
    def one(m, xk):
        gg = actuation_matrix(m.prepare(), xk)
        return jnp.max(jnp.abs(gg - jnp.eye(m.n_channels, dtype=gg.dtype)))

    return jax.vmap(one, in_axes=(0 if per_agent else None, 0))(model, x)


def actuation_residual(model: AbstractAgentModel, x: Float[Array, "rho C"]) -> float:
    """max |G(x) G^+(x) - I| at the state x of ONE agent (unbatched model); 0 up to rounding
    for a fully actuated model. Concrete values only (it returns a Python float)."""
    return float(actuation_residuals(model, jnp.asarray(x)[None])[0])


def actuation_tolerance(dtype) -> float:
    """The residual accepted as rounding: 1e-6, or 64 ulps of the dtype if that is larger
    (float32: 7.6e-6; the 3x3 cofactor inverse of the omni robot loses ~cond(B) ~ 10 ulps)."""
    return max(1e-6, 64 * float(np.finfo(np.dtype(dtype)).eps))
