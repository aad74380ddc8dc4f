"""mowr_jax: batched, differentiable simulation of observer-based distributed sliding-mode
consensus control of omnidirectional robot teams (JAX).

Typical use::

    import mowr_jax as mj
    spec = mj.paper.examples.example_spec(2, "noise_disturbance", "super_twisting")
    teams = mj.broadcast_team(mj.paper.examples.build_team(spec), 256)
    result = mj.simulate(teams, mj.paper.examples.default_config(2))
    result.metrics["consensus_time"]  # (256,) seconds

Importing the package imports nothing heavy (attributes load on first use), so the CLI can set
XLA flags (e.g. the host device count) before JAX starts. No module sets flags on import.
"""

import importlib

__version__ = "0.1.0"

_ATTRS = {
    "Disturbance": ("disturbance", "Disturbance"),
    "SimConfig": ("engine", "SimConfig"),
    "SimResult": ("engine", "SimResult"),
    "Status": ("engine", "Status"),
    "Team": ("engine", "Team"),
    "broadcast_team": ("engine", "broadcast_team"),
    "make_team": ("engine", "make_team"),
    "simulate": ("engine", "simulate"),
    "stack_teams": ("engine", "stack_teams"),
    "Topology": ("graph", "Topology"),
    "LeaderReference": ("leader", "LeaderReference"),
    "METRIC_NAMES": ("metrics", "METRIC_NAMES"),
}
_MODULES = ("controllers", "paper", "graph", "models", "observers", "random_streams",
            "switching", "studies", "reports", "tuning", "engine")

__all__ = sorted(_ATTRS) + list(_MODULES)


def __getattr__(name):
    if name in _ATTRS:
        module, attr = _ATTRS[name]
        return getattr(importlib.import_module(f".{module}", __name__), attr)
    if name in _MODULES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'mowr_jax' has no attribute {name!r}")
