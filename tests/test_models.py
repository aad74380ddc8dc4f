"""Agent models (mowr_jax.models) against the formulas of shared notes §4 (3-wheel robot) and §5
(Mecanum robot), rebuilt here in plain numpy, independently of the package's code.

Tolerances: comparisons against numbers printed with 3 decimals (notes §4) use atol 5e-4 (half a
unit of the last printed digit); comparisons of the package's float64 arithmetic with the same
formula evaluated in numpy use rtol 1e-12 / atol 1e-12 (a few ulps on O(1..100) values; any wrong
term, sign or factor is O(1e-2) or more). conftest.py enables float64.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mowr_jax import graph
from mowr_jax.controllers import make_controller
from mowr_jax.engine import make_team
from mowr_jax.leader import LeaderReference
from mowr_jax.models import (
    TABLE1,
    AbstractAgentModel,
    IntegratorChain,
    Mecanum4,
    Omni3,
    Omni3Params,
    actuation_residual,
)
from mowr_jax.observers import make_observer

TIGHT = dict(rtol=1e-12, atol=1e-12)  # float64 vs float64 of the same formula


# ------------------------------------------------------------------ 3-wheel robot (notes §4)
def _omni3_expected(p: dict):
    """A (diagonal), B, K (diagonal) of notes §4, in numpy."""
    c = p["l"] * p["Kt"] / (p["Ra"] * p["r"])
    e = p["l"] ** 2 * p["Kt"] ** 2 / (p["Ra"] * p["r"] ** 2)
    M, In, b, d = p["M"], p["In"], p["b"], p["delta"]
    A = -np.array([1.5 * e / M + p["Bv"] / M, 1.5 * e / M + p["Bvn"] / M,
                   3 * b**2 * e / In + p["Bw"] / In])
    B = c * np.array([[-math.cos(d) / M, 0.0, math.cos(d) / M],
                      [math.sin(d) / M, -1.0 / M, math.sin(d) / M],
                      [b / In, b / In, b / In]])
    K = -np.array([p["Cv"] / M, p["Cvn"] / M, p["Cw"] / In])
    return A, B, K


NOTES_A = np.array([-7.513, -7.180, -8.376])
NOTES_B = np.array([[-1.114, 0.0, 1.114], [0.643, -1.286, 0.643], [7.718, 7.718, 7.718]])
NOTES_K = np.array([-0.800, -0.533, -0.140])


def test_table1_matrices_match_notes_printed_values():
    m = Omni3Params.table1().prepare()
    assert isinstance(m, Omni3)
    # atol 5e-4: the notes print 3 decimals
    np.testing.assert_allclose(np.asarray(m.A), NOTES_A, atol=5e-4, rtol=0)
    np.testing.assert_allclose(np.asarray(m.B), NOTES_B, atol=5e-4, rtol=0)
    np.testing.assert_allclose(np.asarray(m.K), NOTES_K, atol=5e-4, rtol=0)


def test_table1_matrices_match_formulas_recomputed_in_numpy():
    A, B, K = _omni3_expected(TABLE1)
    # the numpy recomputation itself reproduces the notes' numbers (guards the formula above)
    np.testing.assert_allclose(A, NOTES_A, atol=5e-4, rtol=0)
    np.testing.assert_allclose(B, NOTES_B, atol=5e-4, rtol=0)
    np.testing.assert_allclose(K, NOTES_K, atol=5e-4, rtol=0)
    m = Omni3Params.table1().prepare()
    np.testing.assert_allclose(np.asarray(m.A), A, **TIGHT)
    np.testing.assert_allclose(np.asarray(m.B), B, **TIGHT)
    np.testing.assert_allclose(np.asarray(m.K), K, **TIGHT)


def test_table1_direct_methods_are_the_matrix_model():
    """Omni3Params.drift / apply_input / right_inverse / rhs equal A x + K sgn x, B u, B^-1 w."""
    A, B, K = _omni3_expected(TABLE1)
    p = Omni3Params.table1()
    x = np.array([[0.3, -0.2, 0.0]])  # w = 0 exercises sgn(0) = 0
    u = np.array([1.0, -2.0, 0.5])
    d = np.array([0.1, 0.2, -0.3])
    np.testing.assert_allclose(np.asarray(p.drift(jnp.asarray(x))), A * x[0] + K * np.sign(x[0]),
                               **TIGHT)
    np.testing.assert_allclose(np.asarray(p.apply_input(jnp.asarray(x), jnp.asarray(u))), B @ u,
                               **TIGHT)
    np.testing.assert_allclose(np.asarray(p.right_inverse(jnp.asarray(x), jnp.asarray(B @ u))), u,
                               rtol=1e-10, atol=1e-10)  # through a 3x3 inverse, cond(B) ~ 10
    rhs = np.asarray(p.rhs(jnp.asarray(x), jnp.asarray(u), jnp.asarray(d)))
    assert rhs.shape == (1, 3)
    np.testing.assert_allclose(rhs[0], A * x[0] + B @ u + K * np.sign(x[0]) + d, **TIGHT)


def test_paper_eq42_printed_matrices():
    m = Omni3.paper_eq42()
    np.testing.assert_array_equal(np.asarray(m.A), [-3.63, -3.51, -5.69])
    np.testing.assert_array_equal(np.asarray(m.K), [-0.98, -1.05, -6.06])
    np.testing.assert_array_equal(
        np.asarray(m.B), [[-0.47, 0.0, 0.47], [0.25, -0.51, 0.25], [5.56, 5.56, 5.56]])
    assert float(m.B[2, 1]) == 5.56  # corrected from the printed 0.51


@pytest.mark.parametrize("model", [Omni3Params.table1().prepare(), Omni3.paper_eq42()],
                         ids=["table1", "paper_eq42"])
def test_B_inv_is_the_inverse(model):
    B, B_inv = np.asarray(model.B), np.asarray(model.B_inv)
    # 1e-12: cofactor inverse of a well-conditioned 3x3 (cond < 20) in float64
    np.testing.assert_allclose(B_inv @ B, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(B @ B_inv, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(B_inv, np.linalg.inv(B), rtol=1e-12, atol=1e-12)


def test_derived_matrices_follow_the_mass():
    """Doubling M halves the M-rows of A, B, K and leaves the inertia row unchanged."""
    base = Omni3Params.table1().prepare()
    heavy = Omni3Params(**{**TABLE1, "M": 2 * TABLE1["M"]}).prepare()
    A, B, K = _omni3_expected({**TABLE1, "M": 2 * TABLE1["M"]})
    np.testing.assert_allclose(np.asarray(heavy.A), A, **TIGHT)
    np.testing.assert_allclose(np.asarray(heavy.B), B, **TIGHT)
    np.testing.assert_allclose(np.asarray(heavy.K), K, **TIGHT)
    np.testing.assert_allclose(np.asarray(heavy.A[:2]), np.asarray(base.A[:2]) / 2, **TIGHT)
    np.testing.assert_allclose(np.asarray(heavy.B[:2]), np.asarray(base.B[:2]) / 2, **TIGHT)
    np.testing.assert_allclose(np.asarray(heavy.K[:2]), np.asarray(base.K[:2]) / 2, **TIGHT)
    np.testing.assert_array_equal(np.asarray(heavy.A[2]), np.asarray(base.A[2]))
    np.testing.assert_array_equal(np.asarray(heavy.B[2]), np.asarray(base.B[2]))
    np.testing.assert_array_equal(np.asarray(heavy.K[2]), np.asarray(base.K[2]))


def test_grad_of_A_wrt_mass_matches_finite_differences():
    def sum_a(M):
        return jnp.sum(Omni3Params(**{**TABLE1, "M": M}).prepare().A)

    M0 = TABLE1["M"]
    g = float(jax.grad(sum_a)(jnp.float64(M0)))
    h = 1e-5
    fd = (float(sum_a(M0 + h)) - float(sum_a(M0 - h))) / (2 * h)
    # central difference in float64: truncation ~h^2 |f'''| ~ 1e-9, rounding ~1e-16 * 10 / h ~ 1e-10
    np.testing.assert_allclose(g, fd, rtol=1e-7)
    # closed form: d/dM of -(3e + Bv + Bvn)/M = (3e + Bv + Bvn)/M^2 (the third entry has no M)
    e = TABLE1["l"] ** 2 * TABLE1["Kt"] ** 2 / (TABLE1["Ra"] * TABLE1["r"] ** 2)
    np.testing.assert_allclose(g, (3 * e + TABLE1["Bv"] + TABLE1["Bvn"]) / M0**2, rtol=1e-12)
    assert g > 1.0  # not a vanishing gradient


# ------------------------------------------------------------------ Mecanum robot (notes §5)
A_, B_, R_ = 0.20, 0.15, 0.05  # the package's documented default geometry
H = np.array([[1, -1, -(A_ + B_)], [1, 1, A_ + B_], [1, -1, A_ + B_], [1, 1, -(A_ + B_)]])
HP = 0.25 * np.array([[1, 1, 1, 1], [-1, 1, -1, 1],
                      [-1 / (A_ + B_), 1 / (A_ + B_), 1 / (A_ + B_), -1 / (A_ + B_)]])
THETAS = [0.0, 0.3, np.pi / 4, np.pi / 2, 2.0, -2.5, 3 * np.pi / 4]


def _rot(theta):
    """The correct rotation of notes §5 (world -> body)."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def _pose(theta):
    return jnp.asarray([[0.7, -1.2, theta]])


def _g_matrix(model, theta):
    """G(theta) as a matrix, column m = apply_input(x, e_m)."""
    x = _pose(theta)
    return np.stack([np.asarray(model.apply_input(x, jnp.eye(model.n_inputs)[m]))
                     for m in range(model.n_inputs)], axis=1)


def _g_pinv_matrix(model, theta):
    x = _pose(theta)
    return np.stack([np.asarray(model.right_inverse(x, jnp.eye(3)[c])) for c in range(3)], axis=1)


def test_mecanum_defaults_and_numpy_H_pseudo_inverse():
    m = Mecanum4()
    assert (float(m.a), float(m.b), float(m.r)) == (A_, B_, R_)
    assert (m.order, m.n_channels, m.n_inputs) == (1, 3, 4)
    np.testing.assert_allclose(HP @ H, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(HP, np.linalg.pinv(H), atol=1e-12)


def test_mecanum_body_kinematics_match_H():
    m = Mecanum4()
    rng = np.random.default_rng(0)
    for _ in range(5):
        twist = rng.normal(size=3)
        u = rng.normal(size=4)
        np.testing.assert_allclose(np.asarray(m.wheel_speeds(jnp.asarray(twist))), H @ twist / R_,
                                   **TIGHT)
        np.testing.assert_allclose(np.asarray(m.body_twist(jnp.asarray(u))), R_ * HP @ u, **TIGHT)


@pytest.mark.parametrize("twist, wheels", [
    ((1.0, 0.0, 0.0), np.ones(4) / R_),                                   # forward
    ((0.0, 1.0, 0.0), np.array([-1.0, 1.0, -1.0, 1.0]) / R_),             # sideways (left)
    ((0.0, 0.0, 1.0), (A_ + B_) / R_ * np.array([-1.0, 1.0, 1.0, -1.0])),  # rotation
], ids=["forward", "sideways", "rotation"])
def test_mecanum_known_twist_wheel_speed_pairs(twist, wheels):
    m = Mecanum4()
    x = _pose(0.0)  # at theta = 0 world and body frames coincide
    np.testing.assert_allclose(np.asarray(m.right_inverse(x, jnp.asarray(twist))), wheels, **TIGHT)
    np.testing.assert_allclose(np.asarray(m.apply_input(x, jnp.asarray(wheels))), twist,
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(m.drift(x)), np.zeros(3), atol=0)


@pytest.mark.parametrize("theta", THETAS)
def test_mecanum_G_is_r_RT_Hp_and_right_inverse_is_exact(theta):
    m = Mecanum4()
    G = _g_matrix(m, theta)
    np.testing.assert_allclose(G, R_ * _rot(theta).T @ HP, **TIGHT)
    Gp = _g_pinv_matrix(m, theta)
    np.testing.assert_allclose(Gp, H @ _rot(theta) / R_, **TIGHT)
    # 1e-11: products of O(10) entries; a singular rotation (the paper's, det = cos 2 theta, 0 at
    # 45 deg) would leave an O(1) error here
    np.testing.assert_allclose(G @ Gp, np.eye(3), atol=1e-11)
    w = np.array([0.4, -0.9, 1.3])
    back = m.apply_input(_pose(theta), m.right_inverse(_pose(theta), jnp.asarray(w)))
    np.testing.assert_allclose(np.asarray(back), w, atol=1e-11)
    assert abs(np.linalg.det(_rot(theta))) == pytest.approx(1.0, abs=1e-12)


def test_mecanum_rotation_direction_at_90_degrees():
    """At theta = 90 deg, body v_x moves the robot in world +Y (and body v_y in world -X)."""
    m = Mecanum4()
    x = _pose(np.pi / 2)
    forward = jnp.asarray(np.ones(4) / R_)  # body v_x = 1
    np.testing.assert_allclose(np.asarray(m.apply_input(x, forward)), [0.0, 1.0, 0.0], atol=1e-12)
    left = jnp.asarray(np.array([-1.0, 1.0, -1.0, 1.0]) / R_)  # body v_y = 1
    np.testing.assert_allclose(np.asarray(m.apply_input(x, left)), [-1.0, 0.0, 0.0], atol=1e-12)
    # and the inverse: world +Y at 90 deg needs the "all wheels forward" speeds
    np.testing.assert_allclose(np.asarray(m.right_inverse(x, jnp.asarray([0.0, 1.0, 0.0]))),
                               np.ones(4) / R_, atol=1e-10)


def test_mecanum_rhs_is_the_pose_rate():
    m = Mecanum4()
    x = _pose(0.7)
    u = jnp.asarray([3.0, -1.0, 2.0, 0.5])
    d = jnp.asarray([0.01, -0.02, 0.03])
    rhs = np.asarray(m.rhs(x, u, d))
    assert rhs.shape == (1, 3)
    np.testing.assert_allclose(rhs[0], R_ * _rot(0.7).T @ HP @ np.asarray(u) + np.asarray(d),
                               **TIGHT)


def test_paper_jacobian_rejects_a_equal_b():
    with pytest.raises(ValueError, match=r"a != b") as err:
        Mecanum4(a=0.2, b=0.2, variant="paper_jacobian")
    msg = str(err.value)
    assert "a = 0.2" in msg and "b = 0.2" in msg


def test_unknown_mecanum_variant_rejected():
    with pytest.raises(ValueError, match=r"Mecanum4\.variant.*paper_jacobian.*standard"):
        Mecanum4(variant="diagonal")


@pytest.mark.parametrize("theta", [0.0, np.pi / 4, 1.1, -2.0])
def test_paper_jacobian_with_a_ne_b(theta):
    a, b, r = 0.25, 0.15, 0.04
    m = Mecanum4(a=a, b=b, r=r, variant="paper_jacobian")
    s, q = math.sqrt(2) / 2, (a - b) / math.sqrt(2)
    Wp = np.array([[s, s, q], [s, -s, q], [-s, -s, q], [-s, s, q]])
    Wp_pinv = np.diag([0.5, 0.5, 1 / (4 * q**2)]) @ Wp.T
    np.testing.assert_allclose(Wp_pinv, np.linalg.pinv(Wp), atol=1e-12)
    G = _g_matrix(m, theta)
    np.testing.assert_allclose(G, -(r / math.sqrt(2)) * _rot(theta).T @ Wp_pinv, **TIGHT)
    Gp = _g_pinv_matrix(m, theta)
    np.testing.assert_allclose(G @ Gp, np.eye(3), atol=1e-11)  # see the standard-variant test


# ------------------------------------------------------------------ integrator chain (eqs 1-3)
def test_integrator_chain_rho2_rhs():
    alpha = np.array([[-1.0, 0.5], [-2.0, 0.25]])  # (rho, C)
    kappa = np.array([0.3, -0.7])
    g = np.array([2.0, 0.5])
    m = IntegratorChain(rho=2, channels=2, alpha=alpha, kappa=kappa, g=g)
    assert (m.order, m.n_channels, m.n_inputs) == (2, 2, 2)
    x = np.array([[0.4, -1.5], [-0.6, 0.0]])  # x[1, 1] = 0: sgn(0) = 0
    u = np.array([1.5, -3.0])
    d = np.array([0.05, 0.1])
    F = alpha[0] * x[0] + alpha[1] * x[1] + kappa * np.sign(x[1])
    expected = np.stack([x[1], F + g * u + d])
    got = np.asarray(m.rhs(jnp.asarray(x), jnp.asarray(u), jnp.asarray(d)))
    np.testing.assert_allclose(got, expected, **TIGHT)
    np.testing.assert_allclose(np.asarray(m.right_inverse(jnp.asarray(x), jnp.asarray(g * u))), u,
                               **TIGHT)


def test_pure_double_integrator_defaults():
    m = IntegratorChain(rho=2, channels=3)
    x = jnp.asarray([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    got = np.asarray(m.rhs(x, jnp.asarray([0.1, 0.2, 0.3]), jnp.zeros(3)))
    np.testing.assert_array_equal(got, [[4.0, 5.0, 6.0], [0.1, 0.2, 0.3]])


# ------------------------------------------------------------------ invalid parameters
@pytest.mark.parametrize("build, field, value", [
    (lambda: Omni3Params(**{**TABLE1, "M": -1.0}), "Omni3Params.M", "-1.0"),
    (lambda: Omni3Params(**{**TABLE1, "r": 0.0}), "Omni3Params.r", "0.0"),
    (lambda: Omni3Params(**{**TABLE1, "Bv": float("nan")}), "Omni3Params.Bv", "nan"),
    (lambda: Omni3Params(**{**TABLE1, "Cw": -0.1}), "Omni3Params.Cw", "-0.1"),
    (lambda: Omni3Params(u_max=float("nan"), **TABLE1), "Omni3Params.u_max", "nan"),
    (lambda: Omni3(A=[float("nan"), 0, 0], B=np.eye(3), K=np.zeros(3)), "Omni3.A", "nan"),
    (lambda: Mecanum4(r=0.0), "Mecanum4.r", "0.0"),
    (lambda: Mecanum4(a=-0.2), "Mecanum4.a", "-0.2"),
    (lambda: Mecanum4(b=float("nan")), "Mecanum4.b", "nan"),
    (lambda: IntegratorChain(rho=0), "IntegratorChain.rho", "0"),
    (lambda: IntegratorChain(rho=1, channels=2, g=[1.0, 0.0]), "IntegratorChain.g", "0."),
    (lambda: IntegratorChain(rho=1, channels=1, alpha=[[float("nan")]]), "IntegratorChain.alpha",
     "nan"),
], ids=["omni_M_neg", "omni_r_zero", "omni_Bv_nan", "omni_Cw_neg", "omni_umax_nan",
        "omni3_A_nan", "mec_r_zero", "mec_a_neg", "mec_b_nan", "chain_rho0", "chain_g0",
        "chain_alpha_nan"])
def test_invalid_parameters_name_the_field(build, field, value):
    with pytest.raises(ValueError) as err:
        build()
    msg = str(err.value)
    assert field in msg, msg
    assert value in msg, msg


def test_singular_B_is_rejected():
    B = [[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    with pytest.raises(ValueError, match=r"Omni3\.B_inv"):
        Omni3(A=np.zeros(3), B=B, K=np.zeros(3))


def test_missing_or_unknown_physical_parameter():
    with pytest.raises(ValueError, match=r"missing \['M'\]"):
        Omni3Params(**{k: v for k, v in TABLE1.items() if k != "M"})
    with pytest.raises(ValueError, match=r"unknown \['mass'\]"):
        Omni3Params(mass=1.0, **TABLE1)


# ------------------------------------------------------------------ parameter class variables
def test_omni3_params_order_and_ranges():
    """The order is part of reproducibility (a study keys one random draw per parameter)."""
    assert list(Omni3Params.parameters) == ["M", "In", "b", "Bv", "Bvn", "Bw", "Cv", "Cvn", "Cw",
                                            "Ra", "r", "l", "Kt"]
    friction = {"Bv", "Bvn", "Bw", "Cv", "Cvn", "Cw"}
    assert all((rng == "nonnegative") == (k in friction) for k, rng in
               Omni3Params.parameters.items())
    assert {k for k, r in Omni3Params.parameters.items() if r != "nonnegative"} == \
        {"M", "In", "b", "Ra", "r", "l", "Kt"}
    assert set(Omni3Params.physical_fields()) == set(TABLE1) and "delta" in Omni3Params.geometry
    assert list(Mecanum4.parameters) == ["a", "b", "r"]
    assert IntegratorChain.parameters == {"alpha": "real", "kappa": "real", "g": "positive"}
    assert list(Omni3.parameters) == ["A", "B", "K"]  # B_inv is derived


def test_friction_may_be_zero_but_not_negative():
    Omni3Params(**{**TABLE1, "Bv": 0.0, "Cw": 0.0})
    with pytest.raises(ValueError, match=r"Omni3Params.Bvn must be finite and >= 0"):
        Omni3Params(**{**TABLE1, "Bvn": -1e-3})
    with pytest.raises(ValueError, match=r"Omni3Params.delta must be finite and > 0"):
        Omni3Params(**{**TABLE1, "delta": 0.0})


# ------------------------------------------------------------------ full actuation, G G^+ = I
class _OneInputTwoChannels(AbstractAgentModel):
    """A user's under-actuated agent: one input pushes both channels, dx/dt = [1, 1]^T u."""

    u_max: jax.Array = eqx.field(default_factory=lambda: jnp.asarray(jnp.inf))
    order = 1
    n_channels = 2
    n_inputs = 1

    def drift(self, x):
        return jnp.zeros_like(x[0])

    def apply_input(self, x, u):
        return jnp.stack([u[0], u[0]])

    def right_inverse(self, x, w):  # the least-squares inverse: G G^+ = [[.5, .5], [.5, .5]]
        return jnp.stack([0.5 * (w[0] + w[1])])


MODELS_AT_STATES = [(Omni3Params.table1(), 0.0), (Omni3.paper_eq42(), 0.4),
                    (Mecanum4(), 2.0), (Mecanum4(variant="paper_jacobian"), -2.5),
                    (IntegratorChain(2, 2, g=[1.0, 3.0]), 1.0)]


@pytest.mark.parametrize("model, theta", MODELS_AT_STATES,
                         ids=["table1", "eq42", "mecanum", "mecanum_paper", "chain2"])
def test_every_model_is_fully_actuated(model, theta):
    x = np.full((model.order, model.n_channels), 0.3)
    x[0, -1] = theta
    # float64 rounding of a well-conditioned G G^+ (cond <= 20): a few ulps
    assert actuation_residual(model, x) < 1e-13


def test_actuation_residual_of_an_under_actuated_model():
    assert actuation_residual(_OneInputTwoChannels(), np.zeros((1, 2))) == 0.5


def _team_with(nominal, plant=None, x0=((0.0, 0.0), (1.0, 1.0))):
    return make_team(nominal=nominal, plant=plant, topology=graph.chain(2),
                     x0=jnp.asarray(x0, float), controller=make_controller("smc1", k1=1.0),
                     observer=make_observer("paper"),
                     leader=LeaderReference.constant(np.zeros(np.shape(x0)[-1])))


def test_make_team_refuses_an_under_actuated_model():
    with pytest.raises(ValueError, match=r"_OneInputTwoChannels \(nominal model\) cannot produce "
                                         r"every commanded rate .* = 0\.5 > 1\.0e-06"):
        _team_with(_OneInputTwoChannels())


def test_make_team_refuses_a_plant_whose_right_inverse_is_stale():
    """B perturbed after construction keeps the old B_inv: that follower's plant is refused."""
    nominal = Omni3.paper_eq42()
    plant = jax.tree_util.tree_map(lambda v: jnp.stack([v, v]), nominal)
    plant = eqx.tree_at(lambda m: m.B, plant, plant.B.at[1].multiply(1.1))
    x0 = np.zeros((2, 3))
    with pytest.raises(ValueError, match=r"Omni3 \(plant\) .* follower 1: max \|G\(x\) G\^\+\(x\) "
                                         r"- I\| = 0\.1"):
        _team_with(nominal, plant, x0)
    _team_with(nominal, jax.tree_util.tree_map(lambda v: jnp.stack([v, v]), nominal), x0)


def test_actuation_is_not_checked_while_tracing():
    shapes = jax.eval_shape(lambda x0: _team_with(_OneInputTwoChannels(), x0=x0),
                            jnp.zeros((2, 2)))
    assert shapes.x0.shape == (2, 1, 2)
