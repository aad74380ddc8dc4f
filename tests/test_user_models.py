"""A user's own model written in ordinary JAX runs on the fast layouts, and one that uses what they
cannot evaluate runs on the vmapped path with a warning, never a crash.

The model below is what a robotics user writes for a planar robot with body-frame thrusters: a
heading rotation (sin, cos, a matrix product), an allocation matrix (``@``), quadratic drag
(``x ** 2``, ``jnp.sum``) and a clipped input (``jnp.clip``). Found with a study written outside
the checkout: ``mowr-jax run`` stopped with a traceback at ``dot_general``, and the fast path
supported none of these primitives. The vmapped path (``SimConfig(path='vmap')``: the per-team
step, vmapped) is the reference here: the same semantics by construction, checked against the
numpy oracle elsewhere (tests/test_engine_vs_oracle.py).
"""

from __future__ import annotations

import math
import warnings

import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

import mowr_jax as mj
from mowr_jax.engine import SimConfig, simulate, simulate_chunk
from mowr_jax.engine.scalarize import UnsupportedPrimitive
from mowr_jax.engine.team import stack_teams

ALLOCATION = np.array([[1.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, -1.0], [0.2, 0.2, 0.2, 0.2]])
"""Body-frame force (x, y) and torque of 4 thrusters."""


class Thrusters(mj.models.AbstractAgentModel):
    """x = (p_x, p_y, heading); 4 thrusters in the body frame; quadratic drag."""

    m: jnp.ndarray
    drag: jnp.ndarray
    u_max: jnp.ndarray
    parameters = {"m": "positive", "drag": "nonnegative"}
    order, n_channels, n_inputs = (property(lambda self, k=k: k) for k in (1, 3, 4))

    def __init__(self, m=1.5, drag=0.3, u_max=jnp.inf):
        self.m, self.drag, self.u_max = (jnp.asarray(v, float) for v in (m, drag, u_max))

    def rotation(self, x):
        c, s = jnp.cos(x[0, 2]), jnp.sin(x[0, 2])
        return jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def drift(self, x):
        speed2 = jnp.sum(x[0, :2] ** 2)
        return -self.drag / self.m * jnp.clip(speed2, 0.0, 4.0) * jnp.ones(3) * 0.1

    def apply_input(self, x, u):
        return self.rotation(x) @ (jnp.asarray(ALLOCATION, x.dtype) @ u) / self.m

    def right_inverse(self, x, w):
        return self.m * (jnp.asarray(np.linalg.pinv(ALLOCATION), x.dtype)
                         @ (self.rotation(x).T @ w))


class IndexedThrusters(Thrusters):
    """The same robot written with indexing and control flow: the rotation assembled by
    ``.at[].set``, the pose split by ``jnp.split``, a sum by ``fori_loop`` (whose counter
    indexes the position), a drag that switches with the speed by ``lax.cond``, and thrusters
    wired in another order (a gather by ``jnp.take``)."""

    WIRING = np.array([1, 0, 3, 2])

    def rotation(self, x):
        c, s = jnp.cos(x[0, 2]), jnp.sin(x[0, 2])
        r = jnp.eye(3, dtype=x.dtype)
        return r.at[0, 0].set(c).at[0, 1].set(-s).at[1, 0].set(s).at[1, 1].set(c)

    def drift(self, x):
        position, _ = jnp.split(x[0], [2])
        speed2 = lax.fori_loop(0, 2, lambda i, acc: acc + position[i] ** 2,
                               jnp.zeros((), x.dtype))
        drag = lax.cond(speed2 > 0.01, lambda: 2.0 * self.drag, lambda: self.drag)
        return -drag / self.m * jnp.clip(speed2, 0.0, 4.0) * jnp.ones(3) * 0.1

    def apply_input(self, x, u):
        allocation = jnp.asarray(ALLOCATION[:, self.WIRING], x.dtype)
        return self.rotation(x) @ (allocation @ jnp.take(u, jnp.asarray(self.WIRING))) / self.m


class PinvThrusters(Thrusters):
    """The same robot, its right inverse by ``jnp.linalg.pinv`` of the constant allocation
    matrix (an SVD of constants: evaluated once when the step is traced)."""

    def right_inverse(self, x, w):
        return self.m * (jnp.linalg.pinv(jnp.asarray(ALLOCATION, x.dtype))
                         @ (self.rotation(x).T @ w))


class SolvedThrusters(Thrusters):
    """The same robot, its right inverse by ``jnp.linalg.solve``: the LU factorisation of the
    constant matrix is evaluated when the step is traced, but the triangular solves of a
    right-hand side computed from the state (a custom linear solve) are not elementwise."""

    def right_inverse(self, x, w):
        a = jnp.asarray(ALLOCATION, x.dtype)
        return self.m * (a.T @ jnp.linalg.solve(a @ a.T, self.rotation(x).T @ w))


def _team(model, n, t=0):
    """A team of ``n`` followers on a path graph; ``t`` sets its noise seeds and headings."""
    edges = [(-1, 0)] + [(i - 1, i) for i in range(1, n)]
    return mj.make_team(
        nominal=model, topology=mj.graph.from_edges(n, edges),
        x0=[[0.3 * math.sin(i + t), 0.2 * math.cos(i), 0.1 * i + 0.05 * t] for i in range(n)],
        controller=mj.controllers.make_controller("super_twisting", k1=2.0, k2=1.5),
        observer=mj.observers.make_observer("sto", l1=6.7, l2=20.0), noise_sigma=0.001,
        seeds=(t, 7),
        leader=mj.LeaderReference.sinusoid(p0=[0.3, 0.0, 0.0], amp=[0.2, 0.1, 0.0],
                                           omega=[1.0, 0.5, 0.0]))


def _teams(model, n, teams=4):
    """``teams`` teams of ``n`` followers, each with its own noise seeds and initial headings."""
    return stack_teams([_team(model, n, t) for t in range(teams)])


def _config(**kw):
    return SimConfig(Ts=0.01, n_steps=40, dtype="float64", **kw)


def _metrics(result):
    return {k: np.asarray(v) for k, v in result.metrics.items()}


@pytest.mark.parametrize("model, n, kernel", [
    (Thrusters, 3, "native"), (Thrusters, 3, "xla"), (Thrusters, 6, "native"),
    (Thrusters, 12, "xla"),
    (IndexedThrusters, 3, "native"), (IndexedThrusters, 6, "native"),
    (IndexedThrusters, 12, "xla"), (PinvThrusters, 3, "native")])
def test_a_user_model_of_ordinary_jax_runs_on_the_fast_layouts(model, n, kernel):
    """3 followers run in the elements layout, 6 and 12 in the swarm layout (engine/config.py's
    thresholds: 5 on the native kernels, 10 on XLA's); no fallback warning on any, and the
    results agree with the vmapped path's to rounding. The second model indexes with constant
    indices, loops and branches on the state, which the fast layouts evaluate as moved
    elements, an unrolled loop and a select (engine/scalarize.py); the third inverts a constant
    matrix with jnp.linalg.pinv, evaluated when the step is traced.

    Tolerance: the two sides differ only in how rounding falls (a dot or a sum associated
    differently, libm's sin and cos in the native kernel against XLA's), about 1e-16 relative
    per operation in float64. Over 40 samples the sliding-mode loop amplifies it (measured:
    at most 3e-15 relative on these metrics); 1e-8 relative is far below anything physical and
    far above that, so a wrong product or a missing term (errors of order 1) still fails."""
    teams = _teams(model(), n)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # neither the layouts nor the kernel fall back
        fast = simulate(teams, _config(kernel=kernel))
    ref = simulate(teams, _config(path="vmap"))
    assert list(fast.status) == list(ref.status) and set(fast.status) == {0}
    for name, value in _metrics(fast).items():
        want = _metrics(ref)[name]
        np.testing.assert_allclose(value, want, rtol=1e-8, atol=1e-12, err_msg=name)
    assert np.any(_metrics(fast)["control_energy"] > 0)  # the thrusters were used


def test_the_layouts_asked_for_by_name_give_the_same_results():
    """The layouts named explicitly (which never fall back) on the same model: the elements
    layout is what 'auto' ran, bit for bit, and the swarm layout (at 3 followers, below its
    automatic threshold) agrees with the vmapped path to the tolerance above. So the
    comparison above compared the fast layouts, not the vmapped path with itself."""
    teams = _teams(Thrusters(), 3)
    auto = _metrics(simulate(teams, _config(kernel="xla")))
    elements = _metrics(simulate(teams, _config(kernel="xla", path="elements")))
    swarm = _metrics(simulate(teams, _config(kernel="xla", path="swarm")))
    ref = _metrics(simulate(teams, _config(path="vmap")))
    for name in auto:
        np.testing.assert_array_equal(elements[name], auto[name], err_msg=name)
        np.testing.assert_allclose(swarm[name], ref[name], rtol=1e-8, atol=1e-12, err_msg=name)


def test_a_step_the_fast_layouts_cannot_evaluate_runs_on_the_vmapped_path_with_a_warning():
    teams = _teams(SolvedThrusters(), 3)
    fallback = r"cannot run this step: .*runs on SimConfig\(path='vmap'\)"
    with pytest.warns(RuntimeWarning, match=fallback) as seen:
        auto = simulate(teams, _config())
    # the step, not the kernel, is what cannot run: no detour through XLA's elements loop
    assert not any("instead of the native kernel" in str(w.message) for w in seen)
    ref = simulate(teams, _config(path="vmap"))
    for name, value in _metrics(auto).items():  # it is the vmapped path: bit for bit
        np.testing.assert_array_equal(value, _metrics(ref)[name], err_msg=name)
    np.testing.assert_array_equal(auto.status, ref.status)
    # the two right inverses are the same map: the results agree to rounding
    fast = simulate(_teams(Thrusters(), 3), _config())
    np.testing.assert_allclose(_metrics(fast)["iae"], _metrics(auto)["iae"], rtol=1e-8)
    with pytest.raises(UnsupportedPrimitive, match="primitive '"):  # asked for by name: refused
        simulate_chunk(teams, _config(), path="elements")
    # the results say which path ran: their last bits depend on it
    assert auto.time_loop == ref.time_loop == "vmapped path, XLA loop"
    assert fast.time_loop.startswith("elements layout, ")


def thruster_team(model="plain"):
    """A study's builder: 3 thruster robots, the right inverse by pinv or by solve."""
    return _team({"plain": Thrusters, "solved": SolvedThrusters}[model](), 3)


def test_a_study_table_records_the_time_loop_each_cell_ran_on(tmp_path):
    """A cell whose step falls back to the vmapped path says so in its rows (``time_loop``),
    and ``mowr-jax run``'s summary lists the time loops with their runs; versions.time_loop
    names only the compiler, which a fallback does not change."""
    from mowr_jax.commands.study_cmd import time_loops_line
    from mowr_jax.studies import Study, read_table, run_study

    study = Study(name="loops", description="d", builder=thruster_team,
                  grid={"model": ("plain", "solved")}, teams_per_cell=2, horizon=0.05)
    with warnings.catch_warnings():  # the fallback's warning: once a process (tested above)
        warnings.simplefilter("ignore", RuntimeWarning)
        table, _ = read_table(run_study(study, str(tmp_path), quiet=True))
    loops = dict(zip(table.model.astype(str), table.time_loop.astype(str)))
    assert loops["solved"] == "vmapped path, XLA loop"
    assert loops["plain"].startswith("elements layout, ")
    assert time_loops_line(table) == (f"time loops: {loops['plain']} (2 runs); "
                                      f"vmapped path, XLA loop (2 runs)")
    assert time_loops_line(table[table.model == "plain"]) == f"time loop: {loops['plain']}"


def test_a_user_model_gives_the_same_bits_in_chunks_of_any_size():
    """XLA's vectorised sin and cos round by position in a loop (tests/test_scalarize.py,
    VECTORISED); the chunks are multiples of 64 teams, so a team's bits do not depend on them."""
    teams = _teams(Thrusters(), 3, teams=70)
    one = simulate(teams, _config(kernel="xla", chunk_size=128))
    two = simulate(teams, _config(kernel="xla", chunk_size=64))
    for name, value in _metrics(one).items():
        np.testing.assert_array_equal(value, _metrics(two)[name], err_msg=name)


class Body6(mj.models.AbstractAgentModel):
    """A fully actuated rigid body of 6 channels (x, y, z and three angles), 6 inputs."""

    m: jnp.ndarray
    u_max: jnp.ndarray
    parameters = {"m": "positive"}
    order, n_channels, n_inputs = (property(lambda self, k=k: k) for k in (1, 6, 6))

    def __init__(self, m=1.0, u_max=jnp.inf):
        self.m, self.u_max = jnp.asarray(m, float), jnp.asarray(u_max, float)

    def drift(self, x):
        return -0.1 * x[0]

    def apply_input(self, x, u):
        return u / self.m

    def right_inverse(self, x, w):
        return self.m * w


def test_six_followers_of_a_six_channel_robot_with_per_channel_gains_run_in_the_elements_layout():
    """N = C = 6 and a gain of shape (6,): the swarm layout, which path='auto' picks from 5
    followers on the native kernel, cannot tell a per-channel gain from a per-follower one and
    refuses it when asked for by name (tests/test_swarm.py); under 'auto' the team runs in the
    elements layout, with a warning, instead of stopping the study."""
    n = 6
    edges = [(-1, 0)] + [(i - 1, i) for i in range(1, n)]
    team = mj.make_team(
        nominal=Body6(), topology=mj.graph.from_edges(n, edges),
        x0=[[0.1 * math.sin(i + k) for k in range(6)] for i in range(n)],
        controller=mj.controllers.make_controller("super_twisting", k1=[2.0, 2.0, 2.0, 1.0, 1.0, 1.0],
                                                  k2=1.5),
        observer=mj.observers.make_observer("sto", l1=6.7, l2=20.0), noise_sigma=0.001,
        leader=mj.LeaderReference(p0=[0.3] * 6))
    teams = stack_teams([team, team])
    with pytest.warns(RuntimeWarning, match=r"controller\.k1.*runs on SimConfig\(path='elements'\)"):
        auto = simulate(teams, _config())
    elements = simulate(teams, _config(path="elements"))
    for name, value in _metrics(auto).items():
        np.testing.assert_array_equal(value, _metrics(elements)[name], err_msg=name)
    assert set(np.asarray(auto.status)) == {0}


@pytest.mark.parametrize("path", ["vmap", "auto"])
def test_a_float32_run_of_a_model_that_makes_float64_constants_keeps_its_dtype(path):
    """``jnp.ones(3)`` in Thrusters.drift is float64 under x64 (which the package enables for
    its float64 runs), so the step's new state came out float64 in a float32 run: the vmapped
    loop's scan stopped with a TypeError (found timing this module's models in float32). Now the
    carry keeps its dtype on every path, and the paths agree to float32 rounding.

    Tolerance: float32 rounding (6e-8 relative per operation) amplified over 40 samples of a
    sliding-mode loop, against the float64 run: 1e-3 relative is far below a wrong term."""
    teams = _teams(Thrusters(), 3)
    run = simulate(teams, _config(path=path).replace(dtype="float32"))
    assert {np.asarray(v).dtype for v in run.metrics.values()} == {np.dtype("float32"), np.dtype(bool)}
    assert set(np.asarray(run.status)) == {0}
    ref = simulate(teams, _config(path="vmap"))
    for name in ("iae", "control_energy"):
        np.testing.assert_allclose(_metrics(run)[name], _metrics(ref)[name], rtol=1e-3,
                                   err_msg=name)
