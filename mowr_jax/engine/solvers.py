"""Fixed-step diffrax solvers for the plant between two sampling instants.

The plant has discontinuous right-hand sides (Coulomb friction sgn(x); the sampled control is
piecewise constant), so adaptive step-size control is not valid input (diffrax issue #729):
the plant is integrated over each sampling period with ``substeps`` fixed steps of an explicit
Runge-Kutta method, the control and disturbance held (zero-order hold).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping

import jax
import numpy as np

SOLVER_NAMES = ("euler", "heun", "midpoint", "ralston", "rk4", "tsit5")
"""The solvers' names, in SimConfig.solver's order of documentation."""


@functools.cache
def _solver_classes() -> dict:
    """Solver names -> diffrax solver classes. diffrax is imported here, on the first lookup,
    not with the engine: importing it takes about 1 s (AMD EPYC, 2 cores; ``python -X
    importtime``), and the default solver (Euler on the fast path) never needs it."""
    from typing import ClassVar

    import diffrax

    class RK4(diffrax.AbstractERK):
        """The classical 4th-order Runge-Kutta method (not shipped by diffrax)."""

        tableau: ClassVar[diffrax.ButcherTableau] = diffrax.ButcherTableau(
            c=np.array([0.5, 0.5, 1.0]),
            b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
            b_error=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]) - np.array([0.0, 0.0, 0.0, 1.0]),
            a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
        )
        interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

        def order(self, terms):
            return 4

    RK4.__qualname__ = "RK4"  # as if defined at the module's top level
    classes = {"euler": diffrax.Euler, "heun": diffrax.Heun, "midpoint": diffrax.Midpoint,
               "ralston": diffrax.Ralston, "rk4": RK4, "tsit5": diffrax.Tsit5}
    assert tuple(classes) == SOLVER_NAMES
    return classes


class _Solvers(Mapping):
    """A read-only mapping of :data:`SOLVER_NAMES` to diffrax solver classes; the names (``in``,
    iteration, ``len``) without importing diffrax, a class (``SOLVERS[name]``) with it."""

    def __getitem__(self, name: str):
        if name not in SOLVER_NAMES:
            raise KeyError(name)
        return _solver_classes()[name]

    def __contains__(self, name) -> bool:
        return name in SOLVER_NAMES

    def __iter__(self):
        return iter(SOLVER_NAMES)

    def __len__(self) -> int:
        return len(SOLVER_NAMES)

    def __repr__(self) -> str:
        return f"SOLVERS{SOLVER_NAMES}"


SOLVERS: Mapping = _Solvers()
"""Solver names -> diffrax solver classes (all explicit, used with fixed steps)."""


def make_solver(name: str):
    """The named diffrax solver; Runge-Kutta stage loops as plain ``lax`` loops
    (``scan_kind='lax'``), which the engine's fast path unrolls (the checkpointed default is for
    adaptive solves)."""
    import diffrax

    cls = SOLVERS[name]
    return cls(scan_kind="lax") if issubclass(cls, diffrax.AbstractRungeKutta) else cls()


def integrate_held(name: str, vector_field, y0, args, t0, dt, substeps: int):
    """y(t0 + dt) from y0 by ``substeps`` fixed steps of the named diffrax solver, through
    ``solver.step`` (args held constant). The reference path of the engine."""
    import diffrax

    solver = make_solver(name)
    term = diffrax.ODETerm(vector_field)
    h = dt / substeps
    y = y0
    state = solver.init(term, t0, t0 + h, y, args)
    for s in range(substeps):  # static, small: unrolled
        ta = t0 + s * h
        y, _, _, state, _ = solver.step(term, ta, ta + h, y, args, state, made_jump=False)
    return y


def integrate_held_unrolled(name: str, vector_field, y0, args, t0, dt, substeps: int):
    """The same steps as :func:`integrate_held`, with the stages written out from the diffrax
    solver's Butcher tableau (``solver.tableau``) instead of diffrax's stage loop.

    The engine's fast path evaluates the step one scalar at a time (scalarize.py), which needs
    straight-line code; diffrax's explicit Runge-Kutta step runs its stages in an Equinox loop.
    Same tableau, same arithmetic up to summation order; tested equal to ``integrate_held``."""
    h = dt / substeps
    y = y0
    if name == "euler":
        for s in range(substeps):
            y = _axpy(y, h, vector_field(t0 + s * h, y, args))
        return y
    tab = SOLVERS[name].tableau
    c = np.concatenate([[0.0], np.asarray(tab.c)])
    rows = [np.zeros(0)] + [np.asarray(r) for r in tab.a_lower]
    b = np.asarray(tab.b_sol)
    for s in range(substeps):
        ta = t0 + s * h
        ks = []
        for stage, (ci, row) in enumerate(zip(c, rows)):
            ys = y
            for j, aij in enumerate(row[:stage]):
                if aij != 0:
                    ys = _axpy(ys, h * aij, ks[j])
            ks.append(vector_field(ta + ci * h, ys, args))
        for j, bj in enumerate(b):
            if bj != 0:
                y = _axpy(y, h * bj, ks[j])
    return y


def _axpy(y, a, k):
    """y + a k over a pytree."""
    return jax.tree_util.tree_map(lambda yi, ki: yi + a * ki, y, k)
