"""Packaging: the shipped studies and the analysis notebook go where the package goes.

The top-level studies/ folder installs as ``mowr_jax.shipped_studies`` (pyproject.toml) and is
found with importlib.resources (``mowr_jax.studies.catalog``). Here: the package list in
pyproject.toml against the source tree, the file list of a wheel built from a clean copy of the
sources (about 10 s: pip builds it in an isolated environment), and the catalog's errors for
study files that fail to import. ``.ci/run`` installs such a wheel into a fresh venv and runs a
study from outside the checkout.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
import zipfile

import pytest

from mowr_jax.studies import available_studies, load_study, notebook_path

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STUDY_FILES = sorted(f for f in os.listdir(os.path.join(ROOT, "studies"))
                     if f.endswith(".py") and not f.startswith("_"))


def _source_packages() -> set[str]:
    found = set()
    for folder, _, files in os.walk(os.path.join(ROOT, "mowr_jax")):
        if "__init__.py" in files and "__pycache__" not in folder:
            found.add(os.path.relpath(folder, ROOT).replace(os.sep, "."))
    return found


def test_pyproject_lists_every_package():
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
        tool = tomllib.load(f)["tool"]["setuptools"]
    listed = set(tool["packages"])
    assert listed - {"mowr_jax.shipped_studies"} == _source_packages(), \
        "pyproject.toml [tool.setuptools] packages must list every package of mowr_jax/"
    assert tool["package-dir"] == {"mowr_jax.shipped_studies": "studies"}
    assert "*.ipynb" in tool["package-data"]["mowr_jax.shipped_studies"]


@pytest.fixture(scope="module")
def built_wheel(tmp_path_factory):
    """(file names in a wheel, the clean copy of the sources it was built from: no build/
    leftovers)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(os.path.join(ROOT, "mowr_jax"), src / "mowr_jax", ignore=ignore)
    shutil.copytree(os.path.join(ROOT, "studies"), src / "studies", ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(os.path.join(ROOT, name), src / name)
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w",
                           str(tmp / "dist"), str(src)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    (wheel,) = (tmp / "dist").glob("mowr_jax-*.whl")
    with zipfile.ZipFile(wheel) as z:
        return set(z.namelist()), src


def test_wheel_ships_the_studies_and_the_notebook(built_wheel):
    wheel_names, src = built_wheel
    shipped = "mowr_jax/shipped_studies/"
    studies = sorted(f for f in os.listdir(src / "studies") if f.endswith((".py", ".ipynb")))
    assert {*STUDY_FILES, "analysis.ipynb"} <= set(studies)
    for name in studies:
        assert shipped + name in wheel_names, name
    assert not [n for n in wheel_names if n.startswith("studies/")]  # only under the package


def test_wheel_ships_every_module_and_nothing_else(built_wheel):
    wheel_names, src = built_wheel  # the modules of the copy the wheel was built from
    modules = {os.path.relpath(os.path.join(folder, f), src).replace(os.sep, "/")
               for folder, _, files in os.walk(src / "mowr_jax")
               for f in files if f.endswith(".py")}
    assert modules <= wheel_names, sorted(modules - wheel_names)
    package_files = {n for n in wheel_names if not n.startswith("mowr_jax-")}
    assert all(n.startswith("mowr_jax/") and n.endswith((".py", ".ipynb"))
               for n in package_files), sorted(package_files)


def test_catalog_finds_every_study_file_and_the_notebook():
    studies = available_studies()
    assert sorted(f"{n}.py" for n in studies) == STUDY_FILES
    for name, path in studies.items():
        assert os.path.isfile(path) and os.path.basename(path) == f"{name}.py"
    assert os.path.basename(notebook_path()) == "analysis.ipynb"
    assert os.path.isfile(notebook_path())
    assert load_study("gain_map").name == "gain_map"


@pytest.mark.parametrize("source, line, needle", [
    ("from mowr_jax.studies import Study\nSTUDY = Study(\n", 2, "SyntaxError: '(' was never "
                                                              "closed"),
    ("import math\nimport no_such_module_for_a_study\n", 2,
     "ModuleNotFoundError: No module named 'no_such_module_for_a_study'"),
    ("X = 1\n\nY = X / 0\n", 3, "ZeroDivisionError: division by zero"),
    ("def f():\n    raise RuntimeError('bad\\nthing')\n\nf()\n", 2, "RuntimeError: bad thing"),
])
def test_study_file_that_fails_to_import_is_a_one_line_error(tmp_path, source, line, needle):
    """ValueError naming the file and its line that failed (the innermost one in the file), in
    one line, without the traceback."""
    path = tmp_path / "broken.py"
    path.write_text(source)
    with pytest.raises(ValueError) as info:
        load_study(str(path))
    message = str(info.value)
    assert message.startswith(f"study file {str(path)!r}, line {line}: "), message
    assert needle in message and "\n" not in message and "Traceback" not in message
    assert info.value.__cause__ is None and info.value.__suppress_context__


def test_cli_prints_a_broken_study_file_as_one_line(tmp_path, capsys):
    from mowr_jax.cli import main

    path = tmp_path / "broken.py"
    path.write_text("STUDY = undefined_name\n")
    assert main(["run", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"mowr-jax run: error: study file {str(path)!r}, line 1: NameError: name "
                   "'undefined_name' is not defined"]
