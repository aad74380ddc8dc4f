"""engine/solvers.py: the solver names and their diffrax classes, and that importing the engine
does not import diffrax (about 1 s of every command's start, which the default Euler solver of
the fast path never needs)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from mowr_jax.engine.solvers import SOLVER_NAMES, SOLVERS, make_solver


def test_solvers_maps_each_name_to_its_diffrax_class():
    import diffrax

    assert list(SOLVERS) == list(SOLVER_NAMES) and len(SOLVERS) == 6
    assert "rk4" in SOLVERS and "dopri5" not in SOLVERS and 4 not in SOLVERS
    expected = {"euler": diffrax.Euler, "heun": diffrax.Heun, "midpoint": diffrax.Midpoint,
                "ralston": diffrax.Ralston, "tsit5": diffrax.Tsit5}
    for name, cls in expected.items():
        assert SOLVERS[name] is cls, name
    rk4 = SOLVERS["rk4"]
    assert issubclass(rk4, diffrax.AbstractERK) and rk4.__qualname__ == "RK4"
    tab = rk4.tableau  # the classical fourth-order method
    np.testing.assert_array_equal(tab.c, [0.5, 0.5, 1.0])
    np.testing.assert_array_equal(tab.b_sol, [1 / 6, 1 / 3, 1 / 3, 1 / 6])
    assert [list(r) for r in tab.a_lower] == [[0.5], [0.0, 0.5], [0.0, 0.0, 1.0]]
    assert dict(SOLVERS) == {**expected, "rk4": rk4}
    with pytest.raises(KeyError):
        SOLVERS["dopri5"]


@pytest.mark.parametrize("name", SOLVER_NAMES)
def test_make_solver_gives_lax_stage_loops(name):
    solver = make_solver(name)
    assert isinstance(solver, SOLVERS[name])
    if name != "euler":
        assert solver.scan_kind == "lax"


def test_importing_the_engine_does_not_import_diffrax():
    code = ("import sys, mowr_jax.engine.simulate, mowr_jax.reference, mowr_jax.studies\n"
            "import json\n"
            "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('diffrax', 'scipy'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout
    imported = json.loads(out)
    assert not [m for m in imported if m.startswith("diffrax")], imported
    assert "scipy.integrate" not in imported, imported
