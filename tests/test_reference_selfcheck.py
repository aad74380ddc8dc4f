"""Self-checks of the independent numpy reference (`mowr_jax/reference/`) against known values.

These do not involve the JAX engine: Table-1 matrices, Mecanum kinematics, the counter-based
random streams, closed-form closed loops, and the scipy "exact" solver.
"""

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from mowr_jax.reference import simulate_numpy
from mowr_jax.reference.numpy_models import (
    make_model,
    mecanum_H,
    mecanum_Hp,
    omni3_matrices,
    rotation,
)
from mowr_jax.reference.numpy_random import lane_keys, mix, normals, normals_from_keys, step_key
from mowr_jax.reference.numpy_sim import _rk_step

TABLE1 = dict(
    Bv=2.0,
    Bvn=1.5,
    Bw=0.024,
    Cv=1.2,
    Cvn=0.8,
    Cw=0.0035,
    b=0.1,
    M=1.5,
    In=0.025,
    Ra=1.66,
    delta=np.pi / 6,
    r=0.035,
    l=19.0,
    Kt=0.0059,
)


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------
def _quiet_disturbance(B, N, C, J=1):
    z = np.zeros((B, N, C))
    zj = np.zeros((B, N, C, J))
    return dict(
        bias=z,
        step_amp=z,
        step_time=z,
        colored_sigma=z,
        colored_omega=z,
        amp=zj,
        omega=zj,
        phase=zj,
    )


def _leader(B, C, p0=0.0, slope=0.0, amp=0.0, omega=0.0, phase=0.0):
    f = lambda v: np.full((B, C), v, dtype=float)  # noqa: E731
    return dict(p0=f(p0), slope=f(slope), amp=f(amp), omega=f(omega), phase=f(phase))


def _scalar_chain_case(controller, gains, *, x_init, p0, Ts, K, substeps=1, eps=1e-3):
    """chain rho=1, C=1, one follower pinned to a constant leader, g=1, alpha=kappa=0."""
    B, N, rho, C = 1, 1, 1, 1
    plant = dict(alpha=np.zeros((B, N, rho, C)), kappa=np.zeros((B, N, C)), g=np.ones((B, N, C)))
    nominal = dict(
        alpha=np.zeros((B, rho, C)), kappa=np.zeros((B, C)), g=np.ones((B, C)), cs=np.ones((B, rho))
    )
    return simulate_numpy(
        model="chain",
        controller=controller,
        observer="smo",
        feed="true",
        solver="euler",
        Ts=Ts,
        n_steps=K,
        substeps=substeps,
        plant=plant,
        nominal=nominal,
        adjacency=np.zeros((B, N, N)),
        pinning=np.ones((B, N)),
        x0=np.full((B, N, rho, C), x_init),
        leader=_leader(B, C, p0=p0),
        disturbance=_quiet_disturbance(B, N, C),
        noise_sigma=np.zeros((B, N, rho, C)),
        gains={k: np.full(B, v) for k, v in gains.items()},
        observer_gains=dict(l1=np.ones(B)),
        seeds=np.array([[1, 2]], dtype=np.uint32),
        eps_consensus=eps,
        eps_reach=eps,
        f_cut=1.0,
        record=True,
    )


def _mecanum_case(solver, substeps, variant="standard"):
    B, N, C = 1, 2, 3
    geo = dict(a=0.2, b=0.15, r=0.05)
    plant = {k: np.full((B, N), v * (1.0 + 0.05 * np.arange(N))) for k, v in geo.items()}
    plant["variant"] = variant
    nominal = {k: np.full((B,), v) for k, v in geo.items()}
    nominal["variant"] = variant
    adj = np.zeros((B, N, N))
    adj[:, 1, 0] = 1.0
    return simulate_numpy(
        model="mecanum4",
        controller="pid",
        observer="sto",
        feed="true",
        solver=solver,
        Ts=0.05,
        n_steps=20,
        substeps=substeps,
        plant=plant,
        nominal=nominal,
        adjacency=adj,
        pinning=np.array([[1.0, 0.0]]),
        x0=np.array([[[[1.0, 1.0, 1.0]], [[-1.0, -1.0, -1.0]]]]),
        leader=_leader(B, C, p0=2.0, slope=0.1, amp=0.3, omega=1.5, phase=0.2),
        disturbance=_quiet_disturbance(B, N, C),
        noise_sigma=np.zeros((B, N, 1, C)),
        gains=dict(kp=np.full(B, 2.0), ki=np.full(B, 0.25), kd=np.full(B, 0.2)),
        observer_gains=dict(l1=np.full(B, 3.0), l2=np.full(B, 2.0)),
        seeds=np.array([[7, 9]], dtype=np.uint32),
        eps_consensus=1e-2,
        eps_reach=1e-2,
        f_cut=2.0,
        record=True,
    )


# ----------------------------------------------------------------------------------------------
# independence
# ----------------------------------------------------------------------------------------------
def _imports(path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from ((0, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            yield node.level, node.module


def test_the_adapter_reads_engine_objects_without_engine_code():
    """adapter.py (engine Teams -> oracle arguments) is the one module allowed to import
    mowr_jax: its model classes, never mowr_jax.engine; and the oracle package does not import
    it."""
    ref_dir = Path(__file__).resolve().parents[1] / "mowr_jax" / "reference"
    for level, name in _imports(ref_dir / "adapter.py"):
        assert level == 0 and name.split(".")[0] in {"numpy", "mowr_jax", "__future__"}, name
        assert not name.startswith("mowr_jax.engine"), name
    assert all(name != "adapter" for _, name in _imports(ref_dir / "__init__.py"))


def test_reference_imports_only_numpy_scipy_and_itself():
    ref_dir = Path(__file__).resolve().parents[1] / "mowr_jax" / "reference"
    for path in ref_dir.glob("*.py"):
        if path.name == "adapter.py":  # the bridge from engine objects (test above)
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level > 0:  # relative: only within mowr_jax/reference
                    assert node.level == 1, f"{path.name} imports outside reference/"
                    continue
                names = [node.module]
            else:
                continue
            for name in names:
                assert name.split(".")[0] in {"numpy", "scipy", "math", "__future__"}, (
                    f"{path.name} imports {name}"
                )


# ----------------------------------------------------------------------------------------------
# models
# ----------------------------------------------------------------------------------------------
def test_omni3_table1_matrices():
    A, B, K = omni3_matrices({k: np.float64(v) for k, v in TABLE1.items()})
    np.testing.assert_allclose(A, [-7.513, -7.180, -8.376], atol=5e-4)
    np.testing.assert_allclose(
        B, [[-1.114, 0, 1.114], [0.643, -1.286, 0.643], [7.718, 7.718, 7.718]], atol=5e-4
    )
    np.testing.assert_allclose(K, [-0.800, -0.533, -0.140], atol=5e-4)


def test_omni3_physical_and_matrix_forms_simulate_identically():
    B, N, C = 2, 3, 3
    A, Bm, K = omni3_matrices({k: np.float64(v) for k, v in TABLE1.items()})
    phys_p = {k: np.full((B, N), v) for k, v in TABLE1.items()}
    phys_n = {k: np.full((B,), v) for k, v in TABLE1.items()}
    mat_p = dict(
        A=np.broadcast_to(A, (B, N, 3)),
        B=np.broadcast_to(Bm, (B, N, 3, 3)),
        K=np.broadcast_to(K, (B, N, 3)),
    )
    mat_n = dict(
        A=np.broadcast_to(A, (B, 3)), B=np.broadcast_to(Bm, (B, 3, 3)), K=np.broadcast_to(K, (B, 3))
    )
    adj = np.zeros((B, N, N))
    adj[:, 1, 0] = adj[:, 2, 1] = 1.0
    common = dict(
        model="omni3",
        controller="super_twisting",
        observer="smo",
        feed="observer",
        Ts=0.01,
        n_steps=100,
        substeps=2,
        solver="heun",
        adjacency=adj,
        pinning=np.tile([1.0, 0.0, 0.0], (B, 1)),
        x0=np.random.default_rng(1).normal(size=(B, N, 1, C)),
        leader=_leader(B, C, p0=0.3, amp=0.2, omega=2.0),
        disturbance=_quiet_disturbance(B, N, C),
        noise_sigma=np.full((B, N, 1, C), 1e-3),
        gains=dict(k1=np.full(B, 2.0), k2=np.full(B, 1.0)),
        observer_gains=dict(l1=np.full(B, 4.0)),
        seeds=np.array([[1, 2], [3, 4]], np.uint32),
        u_max=np.full(B, 12.0),
        eps_consensus=0.05,
        eps_reach=0.05,
        f_cut=5.0,
        record=True,
    )
    a = simulate_numpy(plant=phys_p, nominal=phys_n, **common)
    b = simulate_numpy(plant=mat_p, nominal=mat_n, **common)
    np.testing.assert_allclose(a["x"], b["x"], rtol=1e-12, atol=1e-12)
    assert np.all(a["status"] == 0)


@pytest.mark.parametrize("a,b", [(0.2, 0.15), (0.3, 0.3), (0.1, 0.25)])
def test_mecanum_hp_is_left_inverse_of_h(a, b):
    np.testing.assert_allclose(mecanum_Hp(a, b) @ mecanum_H(a, b), np.eye(3), atol=1e-14)


def test_mecanum_twist_wheel_speed_pairs():
    a, b, r = 0.2, 0.15, 0.05
    m = make_model(
        "mecanum4",
        dict(a=np.array([a]), b=np.array([b]), r=np.array([r])),
        team_axis_only=True,
        where="nominal",
    )  # leading (1, 1)
    theta0 = np.zeros((1, 1, 1, 3))  # pose with theta = 0: body frame == world frame
    cases = {  # world rate [dX, dY, dtheta] -> wheel speeds FL, FR, RR, RL [rad/s]
        (1.0, 0.0, 0.0): np.array([1, 1, 1, 1]) / r,  # pure forward
        (0.0, 1.0, 0.0): np.array([-1, 1, -1, 1]) / r,  # pure left
        (0.0, 0.0, 1.0): (a + b) * np.array([-1, 1, 1, -1]) / r,  # pure rotation (CCW)
    }
    for twist, wheels in cases.items():
        w = np.array(twist).reshape(1, 1, 3)
        np.testing.assert_allclose(m.right_inverse(theta0, w)[0, 0], wheels, atol=1e-12)
        np.testing.assert_allclose(
            m.input_map(theta0, wheels.reshape(1, 1, 4))[0, 0], twist, atol=1e-12
        )
    # heading pi/2: a world +Y velocity is body-forward, so all wheels spin at 1/r
    pose = np.array([0.0, 0.0, np.pi / 2]).reshape(1, 1, 1, 3)
    np.testing.assert_allclose(
        m.right_inverse(pose, np.array([[[0.0, 1.0, 0.0]]]))[0, 0], np.full(4, 1 / r), atol=1e-12
    )
    np.testing.assert_allclose(rotation(0.3) @ rotation(0.3).T, np.eye(3), atol=1e-15)


@pytest.mark.parametrize("variant", ["standard", "paper_jacobian"])
def test_mecanum_g_gplus_is_identity(variant):
    rng = np.random.default_rng(3)
    p = dict(a=np.array([0.2]), b=np.array([0.15]), r=np.array([0.05]), variant=variant)
    m = make_model("mecanum4", p, team_axis_only=True, where="nominal")
    pose = rng.normal(size=(1, 5, 1, 3))
    w = rng.normal(size=(1, 5, 3))
    np.testing.assert_allclose(m.input_map(pose, m.right_inverse(pose, w)), w, atol=1e-12)


def test_paper_jacobian_rejects_equal_a_b():
    p = dict(a=np.array([0.2]), b=np.array([0.2]), r=np.array([0.05]), variant="paper_jacobian")
    with pytest.raises(ValueError, match=r"a != b.*a=.*b="):
        make_model("mecanum4", p, team_axis_only=True, where="nominal")
    with pytest.raises(ValueError, match=r"a != b.*a=.*b="):
        bad = dict(
            a=np.full((1, 2), 0.2),
            b=np.full((1, 2), 0.2),
            r=np.full((1, 2), 0.05),
            variant="paper_jacobian",
        )
        nominal = dict(
            a=np.array([0.2]), b=np.array([0.1]), r=np.array([0.05]), variant="paper_jacobian"
        )
        B, N, C = 1, 2, 3
        simulate_numpy(
            model="mecanum4",
            controller="smc1",
            observer="paper",
            feed="true",
            Ts=0.01,
            n_steps=2,
            substeps=1,
            plant=bad,
            nominal=nominal,
            adjacency=np.zeros((B, N, N)),
            pinning=np.ones((B, N)),
            x0=np.zeros((B, N, 1, C)),
            leader=_leader(B, C),
            disturbance=_quiet_disturbance(B, N, C),
            noise_sigma=np.zeros((B, N, 1, C)),
            gains=dict(k1=np.ones(B)),
            observer_gains={},
            seeds=np.zeros((B, 2), np.uint32),
            eps_consensus=0.1,
            eps_reach=0.1,
            f_cut=1.0,
        )


# ----------------------------------------------------------------------------------------------
# random streams
# ----------------------------------------------------------------------------------------------
def _py_mix(x):
    m = 0xFFFFFFFF
    x ^= x >> 16
    x = (x * 0x7FEB352D) & m
    x ^= x >> 15
    x = (x * 0x846CA68B) & m
    return x ^ (x >> 16)


def _py_normal(s0, s1, k, q, c):
    m = 0xFFFFFFFF
    step = _py_mix((k + s1) & m)
    total = 0.0
    for j in (0, 1):
        lane = _py_mix((s0 + 0x9E3779B9 * ((q << 24) | (c << 1) | j)) & m)
        h = _py_mix(step ^ lane)
        total += ((h & 0xFFFF) + 0.5) / 65536 + ((h >> 16) + 0.5) / 65536
    return math.sqrt(3.0) * (total - 2.0)


def test_random_stream_bit_exact_against_python_ints():
    seeds = np.array([[0, 0], [0xFFFFFFFF, 0xDEADBEEF], [12345, 0x80000000]], dtype=np.uint32)
    xs = np.array([0, 1, 0x7FFFFFFF, 0xFFFFFFFF, 0x12345678], dtype=np.uint32)
    assert [int(v) for v in mix(xs)] == [_py_mix(int(v)) for v in xs]
    assert int(step_key(seeds, 0xFFFFFFFF)[1]) == _py_mix((0xFFFFFFFF + 0xDEADBEEF) & 0xFFFFFFFF)
    for q in (0, 1):
        for k in (0, 5, 0xFFFFFFFF):
            got = normals(seeds, q, k, 7)
            for b, (s0, s1) in enumerate(seeds.tolist()):
                want = [_py_normal(s0, s1, k, q, c) for c in range(7)]
                np.testing.assert_allclose(got[b], want, rtol=0, atol=1e-15)


def test_random_stream_moments_over_a_million_draws():
    seeds = np.array([[11, 22], [33, 44]], dtype=np.uint32)
    lanes = lane_keys(seeds, 0, 1000)
    n = np.stack([normals_from_keys(seeds, lanes, k) for k in range(500)])  # (500, 2, 1000)
    flat = n.ravel()
    count = flat.size  # 1e6
    # Irwin-Hall(4), standardised: variance 1, fourth moment 3 - 6/20 = 2.7.
    se_mean = 1.0 / math.sqrt(count)  # 1.0e-3
    se_var = math.sqrt((2.7 - 1.0) / count)  # 1.3e-3
    assert abs(flat.mean()) < 5 * se_mean
    assert abs(flat.var() - 1.0) < 5 * se_var
    assert np.abs(flat).max() <= 2 * math.sqrt(3.0)
    # no correlation across steps, lanes or teams (each estimate has se ~ 1/sqrt(count/2))
    se_corr = 1.0 / math.sqrt(count / 2)
    assert abs(np.mean(n[1:] * n[:-1])) < 5 * se_corr
    assert abs(np.mean(n[:, :, 1:] * n[:, :, :-1])) < 5 * se_corr
    assert abs(np.mean(n[:, 0] * n[:, 1])) < 5 * se_corr


def test_random_stream_deterministic_and_batch_independent():
    seeds = np.array([[1, 2], [3, 4], [5, 6]], dtype=np.uint32)
    a = normals(seeds, 1, 42, 12)
    np.testing.assert_array_equal(a, normals(seeds, 1, 42, 12))
    np.testing.assert_array_equal(a[1:2], normals(seeds[1:2], 1, 42, 12))  # batch size
    np.testing.assert_array_equal(a[:, :5], normals(seeds, 1, 42, 5))  # lane count
    assert not np.array_equal(a, normals(seeds, 0, 42, 12))  # stream
    assert not np.array_equal(a, normals(seeds, 1, 43, 12))  # step
    assert not np.array_equal(a[0], a[1])  # seed


# ----------------------------------------------------------------------------------------------
# closed loop, closed form
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("substeps", [1, 3])
def test_pid_proportional_closed_form(substeps):
    kp, Ts, K, X, L = 4.0, 0.05, 60, -0.7, 1.3
    out = _scalar_chain_case(
        "pid", dict(kp=kp, ki=0.0, kd=0.0), x_init=X, p0=L, Ts=Ts, K=K, substeps=substeps, eps=1e-3
    )
    q = (1.0 - kp * Ts) ** np.arange(K)
    err = (L - X) * q  # z_k = x0 - x_k, x_{k+1} = x_k + Ts kp (x0 - x_k)
    np.testing.assert_allclose(out["x"][0, :, 0, 0, 0], L - err, rtol=0, atol=1e-13)
    np.testing.assert_allclose(out["z"][0, :, 0, 0], err, rtol=0, atol=1e-13)
    np.testing.assert_allclose(out["u"][0, :, 0, 0], kp * err, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out["t"], Ts * np.arange(K), atol=1e-15)
    # metrics of the same closed form
    k_star = np.max(np.nonzero(np.abs(err) > 1e-3)[0])
    assert out["consensus_time"][0] == pytest.approx((k_star + 1) * Ts, abs=1e-12)
    assert out["reaching_time"][0] == pytest.approx((k_star + 1) * Ts, abs=1e-12)
    assert out["converged"][0] and out["status"][0] == 0
    np.testing.assert_allclose(out["iae"], Ts * np.sum(np.abs(err)), rtol=1e-12)
    np.testing.assert_allclose(
        out["itae"], Ts * np.sum(Ts * np.arange(K) * np.abs(err)), rtol=1e-12
    )
    np.testing.assert_allclose(out["control_energy"], Ts * np.sum((kp * err) ** 2), rtol=1e-12)
    np.testing.assert_allclose(out["peak_control"], kp * abs(L - X), rtol=1e-12)
    np.testing.assert_allclose(
        out["chatter_tv_rate"], np.sum(np.abs(np.diff(kp * err))) / (K * Ts), rtol=1e-12
    )
    assert out["chatter_switch_rate"][0] == 0.0
    k0 = math.ceil(0.8 * K - 1e-9)
    np.testing.assert_allclose(out["final_error_rms"], np.sqrt(np.mean(err[k0:] ** 2)), atol=1e-13)
    np.testing.assert_allclose(
        out["observer_error_rms"], np.sqrt(np.mean((out["xhat"] - out["x"]) ** 2)), rtol=1e-12
    )


def test_linear_consensus_closed_form():
    """linear_consensus on single integrators (g = 1, no drift, true state, constant leader):
    delta_{k+1} = (I - Ts k (L + B)) delta_k, so delta_k is a matrix power of delta_0; u = k z,
    z = -(L + B) delta."""
    B, N, C, k, Ts, K = 1, 3, 2, 2.5, 0.02, 50
    adj = np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.5], [0.0, 2.0, 0.0]]])
    pin = np.array([[1.5, 0.0, 0.3]])
    lb = np.diag(adj[0].sum(1) + pin[0]) - adj[0]
    x_init = np.array([[[[0.3, -1.0]], [[-0.5, 2.0]], [[1.2, 0.4]]]])
    leader = _leader(B, C, p0=0.7)
    out = simulate_numpy(
        model="chain", controller="linear_consensus", observer="paper", feed="true",
        Ts=Ts, n_steps=K, substeps=1,
        plant=dict(alpha=np.zeros((B, N, 1, C)), kappa=np.zeros((B, N, C)), g=np.ones((B, N, C))),
        nominal=dict(alpha=np.zeros((B, 1, C)), kappa=np.zeros((B, C)), g=np.ones((B, C)),
                     cs=np.ones((B, 1))),
        adjacency=adj, pinning=pin, x0=x_init, leader=leader,
        disturbance=_quiet_disturbance(B, N, C), noise_sigma=np.zeros((B, N, 1, C)),
        gains=dict(k=np.full(B, k)), observer_gains={}, seeds=np.array([[3, 4]], dtype=np.uint32),
        eps_consensus=1e-3, eps_reach=1e-3, f_cut=1.0, record=True)
    step = np.eye(N) - Ts * k * lb
    delta = [x_init[0, :, 0] - 0.7]
    for _ in range(K - 1):
        delta.append(step @ delta[-1])
    delta = np.stack(delta)  # (K, N, C)
    np.testing.assert_allclose(out["x"][0, :, :, 0] - 0.7, delta, rtol=0, atol=1e-13)
    z = -np.einsum("ij,kjc->kic", lb, delta)
    np.testing.assert_allclose(out["z"][0], z, rtol=0, atol=1e-13)
    np.testing.assert_allclose(out["u"][0], k * z, rtol=0, atol=1e-12)
    assert out["status"][0] == 0


def test_smc1_reaches_band_in_bounded_time():
    k1, Ts, K, X, L = 2.0, 0.01, 120, 0.0, 1.005
    out = _scalar_chain_case(
        "smc1", dict(k1=k1), x_init=X, p0=L, Ts=Ts, K=K, eps=k1 * Ts * (1 + 1e-9)
    )
    z = out["z"][0, :, 0, 0]
    band = k1 * Ts * (1 + 1e-9)
    first = int(np.argmax(np.abs(z) <= band))
    assert first * Ts <= abs(L - X) / k1 + Ts
    assert np.all(np.abs(z[first:]) <= band)  # and stays in the band
    assert out["reaching_time"][0] == pytest.approx(first * Ts, abs=1e-12)
    assert out["reaching_time"][0] <= abs(L - X) / k1 + Ts
    assert out["chatter_switch_rate"][0] > 0  # the relay chatters inside the band


def test_nonfinite_state_sets_status():
    """An input that overflows (kp (x0 - x) = -1e310 = -inf) makes the state non-finite:
    status 1, ahead of the |x| > 1e6 divergence it also is."""
    out = _scalar_chain_case("pid", dict(kp=1e300, ki=0.0, kd=0.0), x_init=1e10, p0=1.0,
                             Ts=0.01, K=5)
    assert out["status"][0] == 1 and not out["converged"][0]


def test_a_nonfinite_initial_state_is_an_invalid_draw():
    """A NaN initial state is not a run that went non-finite but an invalid input: status 4
    (invalid parameters), which takes precedence (docs/semantics.md, "Status")."""
    out = _scalar_chain_case("smc1", dict(k1=1.0), x_init=np.nan, p0=1.0, Ts=0.01, K=5)
    assert out["status"][0] == 4 and not out["converged"][0]


# ----------------------------------------------------------------------------------------------
# solvers
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "solver,order", [("euler", 1), ("heun", 2), ("midpoint", 2), ("ralston", 2), ("rk4", 4)]
)
def test_rk_local_error_order(solver, order):
    f = lambda y: -y  # noqa: E731
    errs = [abs(_rk_step(f, np.array(1.0), h, solver) - math.exp(-h)) for h in (0.1, 0.05)]
    assert math.log2(errs[0] / errs[1]) == pytest.approx(order + 1, abs=0.15)


@pytest.mark.parametrize("variant", ["standard", "paper_jacobian"])
def test_exact_solver_matches_rk4_on_mecanum(variant):
    exact = _mecanum_case("exact", 1, variant)
    rk4 = _mecanum_case("rk4", 20, variant)
    np.testing.assert_allclose(rk4["x"], exact["x"], rtol=0, atol=1e-8)
    assert np.all(rk4["status"] == 0)
    assert np.max(np.abs(np.diff(rk4["x"][0, :, 0, 0, 2]))) > 1e-3  # the heading does move


# ----------------------------------------------------------------------------------------------
# leader, disturbance and measurement, rebuilt from the spec formulas
# ----------------------------------------------------------------------------------------------
def test_leader_disturbance_and_measurement_streams():
    B, N, rho, C, J, K, Ts = 2, 2, 3, 2, 2, 30, 0.1
    rng = np.random.default_rng(5)
    seeds = np.array([[10, 20], [30, 40]], dtype=np.uint32)
    lead = dict(
        p0=rng.normal(size=(B, C)),
        slope=rng.normal(size=(B, C)),
        amp=rng.normal(size=(B, C)),
        omega=rng.uniform(0.5, 2, (B, C)),
        phase=rng.normal(size=(B, C)),
    )
    dist = dict(
        bias=rng.normal(size=(B, N, C)),
        step_amp=rng.normal(size=(B, N, C)),
        step_time=rng.uniform(0, K * Ts, (B, N, C)),
        colored_sigma=rng.uniform(0.1, 1, (B, N, C)),
        colored_omega=rng.uniform(0.5, 3, (B, N, C)),
        amp=rng.normal(size=(B, N, C, J)),
        omega=rng.uniform(0, 3, (B, N, C, J)),
        phase=rng.normal(size=(B, N, C, J)),
    )
    sigma = rng.uniform(0.01, 0.1, (B, N, rho, C))
    x_init = rng.normal(size=(B, N, rho, C))
    out = simulate_numpy(
        model="chain",
        controller="paper_hosm",
        observer="paper",
        feed="measurement",
        switching="tanh",
        switching_width=0.1,
        Ts=Ts,
        n_steps=K,
        substeps=2,
        solver="midpoint",
        plant=dict(
            alpha=np.full((B, N, rho, C), -0.5), kappa=np.full((B, N, C), 0.1), g=np.ones((B, N, C))
        ),
        nominal=dict(
            alpha=np.full((B, rho, C), -0.5),
            kappa=np.full((B, C), 0.1),
            g=np.ones((B, C)),
            cs=np.tile([1.0, 2.0, 1.0], (B, 1)),
        ),
        adjacency=np.tile([[0.0, 0.0], [1.0, 0.0]], (B, 1, 1)),
        pinning=np.tile([1.0, 0.0], (B, 1)),
        x0=x_init,
        leader=lead,
        disturbance=dist,
        noise_sigma=sigma,
        gains=dict(k1=np.ones(B), k2=np.full(B, 0.5)),
        observer_gains={},
        seeds=seeds,
        eps_consensus=0.1,
        eps_reach=0.1,
        f_cut=1.0,
        record=True,
    )
    t = Ts * np.arange(K)[None, :, None]  # (1, K, 1)
    arg = lead["omega"][:, None] * t + lead["phase"][:, None]
    A, W = lead["amp"][:, None], lead["omega"][:, None]
    want = [
        lead["p0"][:, None] + lead["slope"][:, None] * t + A * np.sin(arg),
        lead["slope"][:, None] + A * W * np.cos(arg),
        -A * W**2 * np.sin(arg),
    ]
    np.testing.assert_allclose(out["x0"], np.stack(want, axis=2), atol=1e-12)
    # disturbance: d_k with the coloured AR(1) part on stream 1, lane i*C + c
    a = np.exp(-Ts * dist["colored_omega"])
    col = dist["colored_sigma"] * normals(seeds, 1, 0xFFFFFFFF, N * C).reshape(B, N, C)
    for k in range(K):
        tk = k * Ts
        d = (
            dist["bias"]
            + dist["step_amp"] * (tk >= dist["step_time"])
            + np.sum(dist["amp"] * np.sin(dist["omega"] * tk + dist["phase"]), axis=-1)
            + col
        )
        np.testing.assert_allclose(out["d"][:, k], d, atol=1e-12)
        col = a * col + np.sqrt(1 - a**2) * dist["colored_sigma"] * normals(
            seeds, 1, k, N * C
        ).reshape(B, N, C)
    # xhat_0 = y_0 = x_0 + sigma n_0 (stream 0, lane (i*rho + l)*C + c)
    y0 = x_init + sigma * normals(seeds, 0, 0, N * rho * C).reshape(B, N, rho, C)
    np.testing.assert_allclose(out["xhat"][:, 0], y0, atol=1e-15)
    assert np.all(out["status"] == 0)
