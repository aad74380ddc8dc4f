"""The shipped studies and the analysis notebook: where they are, and loading a study file.

The top-level ``studies/`` folder of the repository installs as the package
``mowr_jax.shipped_studies`` (pyproject.toml maps it), so wheel and editable installs find the
same files through ``importlib.resources``. An editable install made before that mapping existed
does not know the package; then the checkout's ``studies/`` folder beside ``mowr_jax/`` is used.

A study file defines ``STUDY = Study(...)`` and runs nothing else at import. A file that cannot
be imported (syntax error, exception, missing module, a call of ``exit()``) is a ``ValueError``
naming the file and the line, in one line (the command line prints it as is).
"""

from __future__ import annotations

import importlib.resources
import importlib.util
import os
import pathlib
import traceback
from importlib.resources.abc import Traversable

SHIPPED_PACKAGE = "mowr_jax.shipped_studies"
NOTEBOOK = "analysis.ipynb"
_CHECKOUT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _root() -> Traversable | None:
    """The folder of the shipped studies (a resource of the installed package), or None."""
    try:
        return importlib.resources.files(SHIPPED_PACKAGE)
    except ModuleNotFoundError:
        pass
    # an editable install older than the package mapping: the checkout's folder
    if os.path.isfile(os.path.join(_CHECKOUT, "pyproject.toml")) and \
            os.path.isdir(os.path.join(_CHECKOUT, "studies")):
        return pathlib.Path(_CHECKOUT, "studies")
    return None


def _shipped() -> dict[str, Traversable]:
    root = _root()
    if root is None:
        return {}
    files = [f for f in root.iterdir() if f.is_file() and f.name.endswith(".py")
             and not f.name.startswith("_")]
    return {f.name[:-3]: f for f in sorted(files, key=lambda f: f.name)}


def available_studies() -> dict[str, str]:
    """name -> file of every shipped study (a path, where the package is on the file system)."""
    return {name: str(f) for name, f in _shipped().items()}


def notebook_path() -> str:
    """The file of the shipped analysis notebook (``studies/analysis.ipynb``)."""
    root = _root()
    notebook = root / NOTEBOOK if root is not None else None
    if notebook is None or not notebook.is_file():
        raise ValueError(f"the analysis notebook {NOTEBOOK} is not installed (package "
                         f"{SHIPPED_PACKAGE})")
    return str(notebook)


def load_study(name_or_path: str):
    """A study by name (a shipped one, see ``available_studies``) or by ``.py`` file path.

    Returns the file's ``STUDY`` (a ``mowr_jax.studies.Study``); raises ``ValueError`` for an
    unknown name, a missing file, a file that fails to import, or one without ``STUDY``."""
    from .definition import Study

    if not isinstance(name_or_path, (str, os.PathLike)):
        raise ValueError(f"a study is a name or a .py file path, got "
                         f"{type(name_or_path).__name__} {name_or_path!r}")
    name_or_path = os.fspath(name_or_path)
    looks_like_path = name_or_path.endswith(".py") or os.sep in name_or_path
    if looks_like_path and os.path.isdir(name_or_path):
        raise ValueError(f"study {name_or_path!r} is a directory; give a .py study file or a "
                         f"study name (see `mowr-jax list`)")
    if looks_like_path and not name_or_path.endswith(".py"):
        raise ValueError(f"study file {name_or_path!r} is not a .py file; a study file is "
                         f"Python defining STUDY = Study(...)")
    if name_or_path.endswith(".py"):
        if not os.path.exists(name_or_path):
            raise ValueError(f"study file {name_or_path!r} does not exist")
        resource = name_or_path if os.path.isfile(name_or_path) else None
        if resource is None:
            raise ValueError(f"study file {name_or_path!r} is not a regular file")
    else:
        resource = _shipped().get(name_or_path)
    if resource is None:
        raise ValueError(f"unknown study {name_or_path!r}; available: "
                         f"{sorted(available_studies())} (or give a path to a .py file)")
    if isinstance(resource, str):
        module = _import_file(resource)
    else:
        with importlib.resources.as_file(resource) as path:  # a real file, even from a zip
            module = _import_file(str(path))
    study = getattr(module, "STUDY", None)
    if not isinstance(study, Study):
        got = "defines no STUDY" if not hasattr(module, "STUDY") else \
            f"defines STUDY as {type(study).__name__}"
        raise ValueError(f"study file {module.__file__!r} {got}; it must define "
                         f"STUDY = Study(...)")
    return study


def _import_file(path: str):
    """Execute a study file as a module (not entered in sys.modules); failures as one line."""
    name = f"mowr_study_{os.path.basename(path)[:-3]}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except (Exception, SystemExit) as err:  # noqa: BLE001 - any failure of user code (an
        # exit() too) becomes one clear line
        raise ValueError(_import_error(path, err)) from None
    return module


def _import_error(path: str, err: BaseException) -> str:
    """'study file PATH, line N: Error: message', N the line of the study file that failed (a
    syntax error in a module it imports also names that module and its line)."""
    same = lambda f: os.path.abspath(f) == os.path.abspath(path)
    in_file = [f for f in traceback.extract_tb(err.__traceback__) if same(f.filename)]
    line = in_file[-1].lineno if in_file else None
    elsewhere = ""
    if isinstance(err, SyntaxError):
        if err.filename and not same(err.filename):
            elsewhere = f" (in {err.filename}, line {err.lineno})"
        else:
            line = err.lineno
        message = f"SyntaxError: {err.msg}"
    else:
        message = str(err) if isinstance(err, ValueError) else f"{type(err).__name__}: {err}"
    text = f"study file {path!r}" + (f", line {line}" if line else "") + f": {message}{elsewhere}"
    return " ".join(text.split())  # one line, whatever the message holds


def user_error(err: BaseException) -> str:
    """An exception raised by user code (a study's builder or factor) in one line: 'Type:
    message (FILE, line N)', FILE:N the deepest frame outside mowr_jax and the libraries."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    frames = [f for f in traceback.extract_tb(err.__traceback__)
              if not os.path.abspath(f.filename).startswith(here + os.sep)
              and "site-packages" not in f.filename and not f.filename.startswith("<frozen")]
    where = f" ({frames[-1].filename}, line {frames[-1].lineno})" if frames else ""
    message = str(err) if isinstance(err, ValueError) else f"{type(err).__name__}: {err}"
    message = " ".join(message.split())
    if len(message) > 240:  # JAX's tracing errors run to paragraphs: their first sentence
        message = message[:237].rsplit(" ", 1)[0] + " ..."
    return f"{message}{where}"
