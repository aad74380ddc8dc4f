"""Team builders: how a study turns the values of one grid cell into a Team.

A builder is any callable (a function, or an ``eqx.Module`` / dataclass instance with
``__call__``) taking the cell's values as keyword arguments and returning a
:class:`~mowr_jax.engine.team.Team`, or ``(team, settings)`` with ``settings`` a dict of
:class:`~mowr_jax.engine.config.SimConfig` fields that differ for this cell. Cell keys that are
SimConfig fields (:data:`CONFIG_KEYS`, e.g. ``Ts`` or ``feed``) go to the config, not to the
builder, unless the builder takes them itself. Optional methods a builder may have:

* ``parameters`` (a tuple of names) and ``defaults`` (a dict): the keywords it takes, when its
  signature does not say (``**kwargs``);
* ``check(**cell)``: cheap validation without building (called when the study is defined);
* ``columns(cell) -> dict``: the label columns of the result table (default: the cell values);
* ``design_bounds(cell) -> {"C": ..., "p": ...}``: the perturbation bounds its gains were
  designed for (tuning reports the controller's sufficient conditions against them).

The paper's examples are two such builders (:mod:`mowr_jax.paper.examples`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import os
from typing import Any

from .factors import qualified_name, value_identity

CONFIG_KEYS = ("Ts", "feed", "solver", "substeps", "eps_reach", "f_cut", "divergence_bound")
"""SimConfig fields a cell may set (the horizon, eps_consensus and chunking are study-wide)."""
_PACKAGE_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@dataclasses.dataclass(frozen=True)
class BuiltCell:
    team: Any        # the cell's base team (unbatched)
    config: dict     # SimConfig settings of the cell (Ts, feed, ...)


def parameters(builder) -> tuple[list[str] | None, dict]:
    """(keyword names the builder takes, or None if it takes **kwargs; their defaults): its
    ``parameters`` attribute (names) and ``defaults`` (dict) if it has them, else its
    signature."""
    declared = getattr(builder, "parameters", None)
    if isinstance(declared, (tuple, list)):
        return list(declared), dict(getattr(builder, "defaults", {}) or {})
    try:
        sig = inspect.signature(builder)  # an object's: its __call__ without self
    except (TypeError, ValueError):
        return None, {}
    names, defaults = [], {}
    for p in sig.parameters.values():
        if p.kind == p.VAR_KEYWORD:
            return None, defaults
        if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY):
            names.append(p.name)
            if p.default is not p.empty:
                defaults[p.name] = p.default
    return names, defaults


def builder_name(builder) -> str:
    return getattr(builder, "label", None) or qualified_name(builder)


def split_cell(builder, cell: dict, owner: str) -> tuple[dict, dict]:
    """(builder keyword arguments, SimConfig settings) of a cell; unknown keys are refused with
    the valid names."""
    names, _ = parameters(builder)
    kwargs, config = {}, {}
    for key, value in cell.items():
        if names is not None and key in names:
            kwargs[key] = value
        elif key in CONFIG_KEYS:
            config[key] = value
        elif names is None:
            kwargs[key] = value
        else:
            raise ValueError(f"{owner}: unknown cell key {key!r} (a grid factor or base value):"
                             f" neither a parameter of the team builder "
                             f"{builder_name(builder)} nor a cell setting; valid: builder "
                             f"parameters {sorted(names)}, settings {list(CONFIG_KEYS)}")
    return kwargs, config


def check_cell(builder, cell: dict, owner: str) -> None:
    """Split the cell and run the builder's cheap ``check`` if it has one."""
    kwargs, _ = split_cell(builder, cell, owner)
    check = getattr(builder, "check", None)
    if callable(check):
        try:
            check(**kwargs)
        except ValueError as err:
            raise ValueError(f"{owner}: {err}") from None


def build_cell(builder, cell: dict, owner: str) -> BuiltCell:
    """Build the base team of a cell (ValueErrors name the study and the cell)."""
    from ..engine.team import Team

    kwargs, config = split_cell(builder, cell, owner)
    try:
        out = builder(**kwargs)
    except ValueError as err:
        raise ValueError(f"{owner}: {err}") from None
    if isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict):
        team, extra = out
        config = {**extra, **config}
    else:
        team = out
    if not isinstance(team, Team):
        raise ValueError(f"{owner}: the team builder {builder_name(builder)} returned "
                         f"{type(team).__name__}, expected a mowr_jax Team (or (Team, dict))")
    bad = [k for k in config if k not in CONFIG_KEYS]
    if bad:
        raise ValueError(f"{owner}: the team builder returned settings {bad}; valid: "
                         f"{list(CONFIG_KEYS)}")
    return BuiltCell(team=team, config=config)


def column_values(builder, cell: dict) -> dict:
    """The label columns of a cell (the builder's ``columns`` or the cell values)."""
    columns = getattr(builder, "columns", None)
    return dict(columns(cell)) if callable(columns) else dict(cell)


def source_digest(obj) -> str | None:
    """sha256 of the source file defining `obj` if it lives outside the package (a study file
    or a user module), else None (the package version identifies it)."""
    target = obj if (inspect.isfunction(obj) or inspect.isclass(obj)) else type(obj)
    try:
        path = inspect.getsourcefile(target)
    except TypeError:
        return None
    if path is None or os.path.abspath(path).startswith(_PACKAGE_DIR + os.sep):
        return None
    try:
        with open(path, "rb") as f:
            return hashlib.sha256(f.read()).hexdigest()[:16]
    except OSError:
        return None


def identity(builder) -> dict:
    """What identifies a builder in the study digest: qualified name, parameters, and the source
    of the file that defines it when that is not part of the package."""
    out = {"builder": qualified_name(builder)}
    if dataclasses.is_dataclass(builder) and not isinstance(builder, type):
        out["parameters"] = {f.name: value_identity(getattr(builder, f.name))
                             for f in dataclasses.fields(builder)}
    elif hasattr(builder, "func") and hasattr(builder, "keywords"):  # functools.partial
        out["builder"] = qualified_name(builder.func)
        out["parameters"] = {"args": value_identity(list(builder.args)),
                             "keywords": value_identity(dict(builder.keywords))}
        builder = builder.func
    digest = source_digest(builder)
    if digest:
        out["source_sha256"] = digest
    return out


def sources(objects) -> dict:
    """{qualified name: source digest} of the objects defined outside the package (factor
    functions, grid values of user classes): hashed into the digest too."""
    out = {}
    for obj in objects:
        digest = source_digest(obj)
        if digest:
            out[qualified_name(obj)] = digest
    return out
