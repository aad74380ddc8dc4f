"""The result table: one row per run, tidy and typed; parquet with key-value metadata."""

from __future__ import annotations

import json
import os
import platform

import numpy as np
import pandas as pd

from ..engine.status import STATUS_NAMES
from ..metrics import METRIC_NAMES

CATEGORICAL = ("study", "model", "controller", "observer", "scenario", "feed",
               "disturbance_family", "status")
METADATA_KEY = b"mowr_jax"


def graph_columns(adjacency: np.ndarray, pinning: np.ndarray) -> dict:
    """edges, pinned count and algebraic connectivity min Re eig(L + B) of each run's graph."""
    a, b = np.asarray(adjacency, float), np.asarray(pinning, float)
    lb = np.eye(a.shape[-1]) * (a.sum(-1) + b)[..., :, None] - a  # L + B, batched
    lam = np.linalg.eigvals(lb).real.min(-1)
    return {"graph_edges": (a > 0).sum((-1, -2)).astype(np.int32),
            "graph_pinned": (b > 0).sum(-1).astype(np.int32),
            "graph_algebraic_connectivity": lam}


RESERVED = ("study", "run_index", "seed", "status", "noise_sigma", "disturbance_amp",
            "disturbance_omega", "graph_edges", "graph_pinned", "graph_algebraic_connectivity",
            *METRIC_NAMES)
"""Columns the table always has; a cell value of one of these names gets the column
``<name>_level`` (e.g. the grid level noise_sigma_level next to the per-run noise_sigma)."""


def cell_columns(study, cell: dict) -> dict:
    """The label columns of a cell: its numbers and strings (objects by their labels) in cell
    order, then the builder's own label columns (builder.columns); dicts and arrays are left
    out (they are in the study definition in the metadata)."""
    from .builder import column_values
    from .factors import value_label

    own = column_values(study.builder, cell)
    label = lambda k, v: study.grid_factor(k).label(v) if k in study.grid else value_label(v)
    out = {}
    for key, value in cell.items():
        if key in own:
            continue
        v = label(key, value)
        if isinstance(v, (bool, int, float, str, np.generic)):
            out[f"{key}_level" if key in RESERVED else key] = v
    for key, value in own.items():
        out[key] = label(key, value) if not isinstance(value, np.generic) else value
    return out


def _column(value, n):
    if isinstance(value, np.generic):
        return np.full(n, value)
    if isinstance(value, bool):
        return np.full(n, value, bool)
    if isinstance(value, int):
        return np.full(n, value, np.int32)
    if isinstance(value, float):
        return np.full(n, value, np.float64)
    return [value] * n


def rows_frame(study, cell: dict, index, teams, sampled: dict, result) -> pd.DataFrame:
    n = len(index)
    cols = {"study": [study.name] * n, "run_index": np.asarray(index, np.int64)}
    for name, value in cell_columns(study, cell).items():
        cols[name] = _column(value, n)
    if "controller" not in cols:  # every table says which controller ran (summaries, plots)
        ctrl = type(teams.controller)
        cols["controller"] = [getattr(ctrl, "name", ctrl.__name__)] * n
    cols["seed"] = np.full(n, study.seed, np.int64)
    cols["status"] = [STATUS_NAMES[int(s)] for s in result.status]
    as64 = lambda v: np.asarray(v, np.float64).reshape(n, -1)
    cols["noise_sigma"] = as64(teams.noise_sigma).max(-1)
    d = teams.disturbance  # the amplitude actually used, whatever the family
    cols["disturbance_amp"] = np.maximum.reduce([
        np.abs(as64(d.amp)).max(-1), np.abs(as64(d.step_amp)).max(-1),
        np.sqrt(2.0) * as64(d.colored_sigma).max(-1)])
    cols["disturbance_omega"] = as64(teams.disturbance.omega).mean(-1)
    for name, value in sampled.items():
        if name not in ("disturbance_omega",):
            cols[name] = np.asarray(value, np.float64).reshape(n)
    cols.update(graph_columns(teams.topology.adjacency, teams.topology.pinning))
    for name in METRIC_NAMES:
        v = np.asarray(result.metrics[name])
        cols[name] = v.astype(bool) if name == "converged" else v.astype(np.float64)
    return pd.DataFrame(cols)


def _metadata(study, manifest) -> dict:
    import jax

    cells = study.cells()
    names = list(dict.fromkeys(k for c in cells for k in cell_columns(study, c)))
    return {"study": study.resolved(), "study_hash": study.digest(), "seed": study.seed,
            "cell_columns": names,
            "versions": manifest["versions"], "chunk_size": manifest["chunk_size"],
            "devices": [str(d) for d in jax.local_devices()],
            "machine": platform.platform(), "python": platform.python_version()}


def write_table(out_dir: str, study, manifest, parts: list[str]) -> str:
    """Consolidate the part files (in run_index order) into table.parquet, atomically.

    Streams one part at a time into a parquet writer, so memory stays at one part's size
    whatever the number of runs; the name columns are dictionary-encoded (pandas categoricals on
    reading)."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    path = os.path.join(out_dir, "table.parquet")
    tmp = f"{path}.tmp-{os.getpid()}"
    meta = {METADATA_KEY: json.dumps(_metadata(study, manifest), default=str).encode()}
    writer, last = None, -1
    try:
        for name in sorted(parts):  # part-CCCC-KKKKK: cell then chunk = run_index order
            table = pq.read_table(os.path.join(out_dir, "parts", name))
            index = table.column("run_index").to_numpy()
            if len(index) and (index[0] <= last or np.any(np.diff(index) <= 0)):
                raise ValueError(f"part {name} is out of run_index order")
            last = int(index[-1]) if len(index) else last
            for i, field in enumerate(table.schema):  # names: pandas categoricals on reading
                if pa.types.is_string(field.type) or pa.types.is_large_string(field.type):
                    table = table.set_column(i, field.name, pc.dictionary_encode(table.column(i)))
            table = table.replace_schema_metadata(meta)
            if writer is None:
                writer = pq.ParquetWriter(tmp, table.schema)
            writer.write_table(table.cast(writer.schema))
    finally:
        if writer is not None:
            writer.close()
    os.replace(tmp, path)
    return path


def read_table(path: str) -> tuple[pd.DataFrame, dict]:
    """(table, metadata) of a result: table.parquet or the directory holding it."""
    import pyarrow.parquet as pq

    if os.path.isdir(path):
        path = os.path.join(path, "table.parquet")
    if not os.path.exists(path):
        raise ValueError(f"no result table at {path!r}")
    table = pq.read_table(path)
    meta = json.loads((table.schema.metadata or {}).get(METADATA_KEY, b"{}"))
    frame = table.to_pandas()
    if "cell_columns" in meta:  # what summaries and figures group by
        frame.attrs["cell_columns"] = list(meta["cell_columns"])
    return frame, meta
