"""The result table: one row per run, tidy and typed; parquet with key-value metadata."""

from __future__ import annotations

import json
import os
import platform

import numpy as np
import pandas as pd

from ..engine.status import STATUS_NAMES
from ..metrics import METRIC_NAMES

CATEGORICAL = ("study", "model", "controller", "observer", "scenario", "feed", "status")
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
    for factor in ("example", "model", "controller", "observer", "scenario", "feed"):
        default = {"observer": "sto", "feed": "observer", "controller": "paper_hosm",
                   "scenario": "noise_disturbance"}.get(factor)
        cols[factor] = [cell.get(factor, default)] * n
    cols["example"] = np.asarray(cols["example"], np.int8)
    cols["seed"] = np.full(n, study.seed, np.int64)
    cols["status"] = [STATUS_NAMES[int(s)] for s in result.status]
    as64 = lambda v: np.asarray(v, np.float64).reshape(n, -1)
    cols["noise_sigma"] = as64(teams.noise_sigma).max(-1)
    cols["disturbance_amp"] = np.abs(as64(teams.disturbance.amp)).max(-1)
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


def write_table(out_dir: str, study, manifest) -> str:
    """Consolidate the part files into table.parquet (sorted by run_index), atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    parts = [pd.read_parquet(os.path.join(out_dir, "parts", p)) for p in manifest["finished"]]
    frame = pd.concat(parts, ignore_index=True).sort_values("run_index", kind="stable")
    frame = frame.drop_duplicates("run_index").reset_index(drop=True)
    for col in CATEGORICAL:
        frame[col] = frame[col].astype("category")
    table = pa.Table.from_pandas(frame, preserve_index=False)
    meta = dict(table.schema.metadata or {})
    meta[METADATA_KEY] = json.dumps(_metadata(study, manifest), default=str).encode()
    table = table.replace_schema_metadata(meta)
    path = os.path.join(out_dir, "table.parquet")
    tmp = f"{path}.tmp-{os.getpid()}"
    pq.write_table(table, tmp)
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
