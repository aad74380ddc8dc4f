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


def rows_frame(study, cell: dict, index, teams, sampled: dict, result) -> pd.DataFrame:
    n = len(index)
    cols = {"study": [study.name] * n, "run_index": np.asarray(index, np.int64)}
    for factor, value in cell.items():  # numeric grid factors as their own columns
        if factor in ("param_error_size", "k1_scale", "k2_scale", "Ts", "n_followers"):
            cols[factor] = np.full(n, value, np.int32 if factor == "n_followers" else np.float64)
        if factor in ("noise_sigma", "disturbance_amp"):  # the grid level (per-run values vary)
            cols[f"{factor}_level"] = np.full(n, value, np.float64)
    for factor in ("example", "model", "controller", "observer", "scenario", "feed",
                   "disturbance_family"):
        default = {"observer": "sto", "feed": "observer", "controller": "paper_hosm",
                   "scenario": "noise_disturbance", "disturbance_family": "sinusoid"}.get(factor)
        cols[factor] = [cell.get(factor, default)] * n
    cols["example"] = np.asarray(cols["example"], np.int8)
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

    return {"study": study.resolved(), "study_hash": study.digest(), "seed": study.seed,
            "versions": manifest["versions"], "chunk_size": manifest["chunk_size"],
            "devices": [str(d) for d in jax.local_devices()],
            "machine": platform.platform(), "python": platform.python_version()}


def write_table(out_dir: str, study, manifest, parts: list[str]) -> str:
    """Consolidate the part files (in run_index order) into table.parquet, atomically.

    Streams one part at a time into a parquet writer, so memory stays at one part's size
    whatever the number of runs; the name columns are dictionary-encoded (pandas categoricals on
    reading)."""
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
            for col in CATEGORICAL:
                i = table.schema.get_field_index(col)
                table = table.set_column(i, col, pc.dictionary_encode(table.column(col)))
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
    return table.to_pandas(), meta
