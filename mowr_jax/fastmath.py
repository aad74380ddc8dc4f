"""sin and cos written as elementwise arithmetic, so that XLA's CPU backend vectorises them.

Why. XLA CPU lowers ``jnp.sin``/``jnp.cos`` (merged into ``sincos``) to a call of the scalar libm
routine per element. In the benchmark workload (Example 2, the Mecanum robots' rotation
R(theta) evaluated for the plant, the observer model and the inverse kinematics every sample)
those calls took 20 % of the run time (``perf record`` of the compiled loop, 4096 teams). The same
function built from multiplies, adds and selects runs in the surrounding vectorised loop.

How. Cody-Waite reduction x = k pi/2 + r with |r| <= pi/4 (pi/2 split into three parts with
trailing zero bits, so that the leading products with k are exact for the moderate k of robot
headings), then the minimax polynomials of Cephes (S. L. Moshier, ``sinf.c``/``cosf.c`` for
float32, ``sin.c`` for float64) on |r| <= pi/4, and the quadrant (k mod 4) by selects. Accuracy
(tests/test_fastmath.py, against numpy in float64, |x| <= 1e3): |error| <= 1.5e-7 in float32 and
<= 4.5e-16 in float64 (measured 9.2e-8 and 2.2e-16, also at |x| = 1e5). Non-finite inputs give
NaN, as with ``jnp.sin``. Differentiable: the derivative of the polynomial approximates cos to the
same accuracy (k has zero derivative).
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax

# pi/2 = P1 + P2 + P3, each with trailing zero bits (Cephes DP1..DP3, doubled)
_PIO2_F32 = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)
_PIO2_F64 = (1.57079625129699707031e0, 7.54978941586159635336e-8, 5.39030285815811905290e-15)
# sin r = r + r z S(z), cos r = 1 - z / 2 + z^2 C(z), z = r^2 (coefficients from the highest power)
_SIN_F32 = (-1.9515295891e-4, 8.3321608736e-3, -1.6666654611e-1)
_COS_F32 = (2.443315711809948e-5, -1.388731625493765e-3, 4.166664568298827e-2)
_SIN_F64 = (1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6,
            -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1)
_COS_F64 = (-1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7,
            2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2)


def _horner(coefficients, z):
    acc = coefficients[0]
    for c in coefficients[1:]:
        acc = acc * z + c
    return acc


def sincos(x):
    """(sin x, cos x) elementwise, for a floating array x (radians); same shape and dtype."""
    x = jnp.asarray(x)
    wide = x.dtype == jnp.float64
    p1, p2, p3 = _PIO2_F64 if wide else _PIO2_F32
    k = lax.round(x * (2.0 / jnp.pi), lax.RoundingMethod.TO_NEAREST_EVEN)
    r = ((x - k * p1) - k * p2) - k * p3
    z = r * r
    sin_r = r + r * z * _horner(_SIN_F64 if wide else _SIN_F32, z)
    cos_r = 1.0 - 0.5 * z + z * z * _horner(_COS_F64 if wide else _COS_F32, z)
    # k mod 4 (two's complement and keeps it in 0..3 for negative k too); a non-finite x gives
    # a NaN r, hence NaN results whatever quadrant its undefined integer conversion picks
    quadrant = lax.convert_element_type(k, jnp.int32) & 3
    odd = (quadrant & 1) == 1
    s = jnp.where(odd, cos_r, sin_r)
    c = jnp.where(odd, sin_r, cos_r)
    s = jnp.where(quadrant >= 2, -s, s)
    c = jnp.where((quadrant == 1) | (quadrant == 2), -c, c)
    return s, c
