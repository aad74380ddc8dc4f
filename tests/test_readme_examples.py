"""The README's "Study your own system" examples, run as a user would: each study file is taken
from the README verbatim, written into a temporary directory outside the checkout, and run with
the command line from there (small teams: --teams 3)."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import numpy as np
import pytest

from mowr_jax.studies import read_table

README = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "README.md")


def readme_study_files() -> dict[str, str]:
    """file name -> source of every ```python block of the README that starts with
    ``# study file: NAME.py``."""
    text = open(README).read()
    blocks = re.findall(r"```python\n(# study file: (\S+\.py)\n.*?)```", text, re.S)
    return {name: source for source, name in blocks}


FILES = readme_study_files()
EXPECTED = {"my_ring.py", "random_heading.py", "my_law.py", "hovercraft.py", "my_formation.py"}


def test_the_readme_has_the_five_examples_each_under_30_lines():
    assert set(FILES) == EXPECTED
    for name, source in FILES.items():  # lines of code: not blank, comment or docstring
        code = [line for line in source.splitlines() if line.strip()
                and not line.strip().startswith(("#", '"""'))]
        assert len(code) < 30, (name, len(code))
        assert "mowr_jax/" not in source  # nothing touches the package


def _run(tmp_path, name):
    (tmp_path / name).write_text(FILES[name])
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    cli = os.path.join(os.path.dirname(sys.executable), "mowr-jax")
    proc = subprocess.run([cli, "run", name, "--teams", "3", "--out", "out", "--quiet",
                           "--devices", "1"], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    table, meta = read_table(str(tmp_path / "out"))
    assert (table.status == "ok").all(), table.status.value_counts()
    return table, meta


@pytest.mark.slow
def test_own_size_geometry_graph_and_one_named_parameter_error(tmp_path):
    table, meta = _run(tmp_path, "my_ring.py")
    assert meta["cell_columns"] == ["controller", "n"] and sorted(table.n.unique()) == [5, 8]
    assert table.radius_error_max.between(0.0, 0.2).all() and (table.radius_error_max > 0).all()
    assert (table.graph_edges == table.n).all()  # the ring: n - 1 + 1 edges, one pin
    assert (table.graph_pinned == 1).all()


@pytest.mark.slow
def test_a_user_defined_random_factor(tmp_path):
    table, _ = _run(tmp_path, "random_heading.py")
    assert table.heading_rms.between(0.0, np.pi).all() and table.heading_rms.nunique() == 6
    assert set(table.controller) == {"paper_hosm", "super_twisting"}


@pytest.mark.slow
def test_a_user_defined_reaching_law_next_to_the_shipped_ones(tmp_path):
    table, _ = _run(tmp_path, "my_law.py")
    assert set(table.controller) == {"super_twisting", "linear_consensus", "exp_reaching"}
    by = table.groupby("controller", observed=True).chatter_tv_rate.median()
    assert by["linear_consensus"] < by["exp_reaching"]  # the relay part chatters


@pytest.mark.slow
def test_a_user_defined_fully_actuated_model(tmp_path):
    table, _ = _run(tmp_path, "hovercraft.py")
    assert set(table.controller) == {"super_twisting", "pid"}
    assert table.param_error_max.between(0.0, 0.2).all()
    assert table.final_error_rms.max() < 0.05


@pytest.mark.slow
def test_a_formation_with_delays_sensor_bias_and_a_dead_wheel(tmp_path):
    table, meta = _run(tmp_path, "my_formation.py")
    assert meta["cell_columns"] == ["controller"]
    assert table.link_delay_max.between(0, 5).all() and (table.link_delay_max > 0).all()
    assert (table.sensor_bias_rms > 0).all()
    assert table.wheel_fault_time.between(2.0, 4.0).all()
    assert table.wheel_fault_wheel.isin([0, 1, 2, 3]).all()
    assert table.wheel_fault_follower.isin(range(5)).all()
