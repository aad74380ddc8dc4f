"""The result table: one row per run, tidy and typed; parquet with key-value metadata."""

from __future__ import annotations

import hashlib
import json
import os
import platform

import numpy as np
import pandas as pd

from ..engine.status import STATUS_NAMES
from ..metrics import METRIC_NAMES

CATEGORICAL = ("study", "model", "controller", "observer", "scenario", "feed",
               "disturbance_family", "status", "time_loop")
METADATA_KEY = b"mowr_jax"
TABLE = "table.parquet"


def graph_columns(adjacency: np.ndarray, pinning: np.ndarray) -> dict:
    """edges, pinned count and algebraic connectivity min Re eig(L + B) of each run's graph.

    The eigenvalues cost O(N^3) a run on the host (2.3 ms at 100 followers, 22 ms at 300: more
    than the simulation of a 2 s run at 300), so they are computed once per distinct graph of
    the batch (runs on a fixed graph, or on a few graphs drawn from a family): the same matrix,
    the same values. A run whose graph has a non-finite weight gets NaN (numpy refuses such a
    matrix; the run's status says what was wrong with it)."""
    a, b = np.asarray(adjacency, float), np.asarray(pinning, float)
    finite = np.isfinite(a).all((-1, -2)) & np.isfinite(b).all(-1)
    first_of, which = _distinct_graphs(a, b, np.flatnonzero(finite))
    lam = np.full(len(a), np.nan)
    if first_of:
        a_eig, b_eig = a[first_of], b[first_of]
        lb = np.eye(a.shape[-1]) * (a_eig.sum(-1) + b_eig)[..., :, None] - a_eig  # L + B
        lam[finite] = np.linalg.eigvals(lb).real.min(-1)[which]
    return {"graph_edges": (a > 0).sum((-1, -2)).astype(np.int32),
            "graph_pinned": (b > 0).sum(-1).astype(np.int32),
            "graph_algebraic_connectivity": lam}


def _distinct_graphs(a: np.ndarray, b: np.ndarray, runs: np.ndarray):
    """(first_of, which): the first run of each distinct (adjacency, pinning) among ``runs``,
    and for each of ``runs`` the position of its graph in first_of. Graphs are told apart by a
    digest of their bytes and then compared whole, so two graphs share an entry only if they
    are equal bit for bit."""
    first_of, which, by_digest = [], [], {}
    for run in runs:
        hasher = hashlib.sha1(np.ascontiguousarray(a[run]))  # no copy of a run's N x N bytes
        hasher.update(np.ascontiguousarray(b[run]))
        digest = hasher.digest()
        found = next((k for k in by_digest.get(digest, ()) if
                      np.array_equal(a[first_of[k]], a[run]) and
                      np.array_equal(b[first_of[k]], b[run])), None)
        if found is None:
            found = len(first_of)
            first_of.append(int(run))
            by_digest.setdefault(digest, []).append(found)
        which.append(found)
    return first_of, np.asarray(which, int)


RESERVED = ("study", "run_index", "seed", "status", "time_loop", "noise_sigma", "disturbance_amp",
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
    # a value that is not one of its grid factor's (a registered controller tuned in a cell of
    # other controllers) is labelled by itself
    label = lambda k, v: study.grid_factor(k).label(v) if (
        k in study.grid and study.grid_factor(k).has(v)) else value_label(v)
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


def controller_name(controller) -> str:
    """The label of a controller object in a table's ``controller`` column."""
    kind = type(controller)
    return getattr(kind, "name", kind.__name__)


def controller_label(study, cell: dict) -> str:
    """What a cell's rows hold in the ``controller`` column: the cell's own label (a grid value
    or a column of the builder's), else the name of the controller its team is built with (a
    builder that fixes its controller)."""
    from .factors import value_label

    columns = cell_columns(study, cell)
    if "controller" in columns:
        return columns["controller"]
    if "controller" in cell:  # a value without a label column (cell_columns drops dicts)
        return value_label(cell["controller"])
    return controller_name(study.base_team(cell).team.controller)


def rows_frame(study, cell: dict, index, teams, sampled: dict, result) -> pd.DataFrame:
    n = len(index)
    cols = {"study": [study.name] * n, "run_index": np.asarray(index, np.int64)}
    for name, value in cell_columns(study, cell).items():
        cols[name] = _column(value, n)
    if "controller" not in cols:  # every table says which controller ran (summaries, plots)
        cols["controller"] = [controller_name(teams.controller)] * n
    # int64 as ever; uint64 only for the seeds beyond it (random_streams.SEED_RANGE)
    cols["seed"] = np.full(n, study.seed, np.int64 if study.seed < 2**63 else np.uint64)
    cols["status"] = [STATUS_NAMES[int(s)] for s in result.status]
    # the layout and time loop the chunk ran on (a fallback of path='auto' included): the
    # results' last bits depend on it, and versions.time_loop names only the compiler
    cols["time_loop"] = [result.time_loop] * n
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
            **({"target": study.resolved()["target"]} if study.target is not None else {}),
            "versions": manifest["versions"], "chunk_size": manifest["chunk_size"],
            "devices": [str(d) for d in jax.local_devices()],
            "machine": platform.platform(), "python": platform.python_version()}


def _dictionary_encoded(table):
    """The string columns dictionary-encoded (pandas categoricals on reading)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    for i, field in enumerate(table.schema):
        if pa.types.is_string(field.type) or pa.types.is_large_string(field.type):
            table = table.set_column(i, field.name, pc.dictionary_encode(table.column(i)))
    return table


def write_table(out_dir: str, study, manifest, expected: dict[str, dict]) -> str:
    """Consolidate the verified part files (in run_index order) into table.parquet, atomically.

    `expected`: part name -> its provenance (``parts.provenance``); every part is checked
    (``parts.read_part``: provenance, sha256, page checksums) before its rows are written, and a
    part that fails is refused, naming the file, with nothing left behind. The table has page
    checksums (checked by ``read_table``). Streams one part at a time into a parquet writer, so
    memory stays at one part's size whatever the number of runs."""
    import pyarrow.parquet as pq

    from .outdir import temporary
    from .parts import read_part, remove_quietly

    path = os.path.join(out_dir, TABLE)
    folder = os.path.join(out_dir, "parts")
    tmp = temporary(path)
    meta = {METADATA_KEY: json.dumps(_metadata(study, manifest), default=str).encode()}
    writer = None
    try:
        for name in sorted(expected):  # part-CCCC-KKKKK: cell then chunk = run_index order
            table, _ = read_part(folder, name, expected[name])
            table = _dictionary_encoded(table).replace_schema_metadata(meta)
            if writer is None:
                writer = pq.ParquetWriter(tmp, table.schema, write_page_checksum=True)
            writer.write_table(table.cast(writer.schema))
        writer.close()
        writer = None
        os.replace(tmp, path)
    except BaseException:
        if writer is not None:
            writer.close()
        remove_quietly(tmp)
        raise
    return path


RESULT_COLUMNS = {"run_index": "integer", "status": "string", "converged": "bool",
                  "consensus_time": "number", "chatter_tv_rate": "number",
                  "chatter_hf_fraction": "number", "final_error_rms": "number"}
"""The columns without which a parquet file is no result table (what summaries read), with
their kind of values."""


def _kind(arrow_type) -> str:
    import pyarrow as pa

    if pa.types.is_dictionary(arrow_type):
        arrow_type = arrow_type.value_type
    if pa.types.is_boolean(arrow_type):
        return "bool"
    if pa.types.is_integer(arrow_type):
        return "integer"
    if pa.types.is_floating(arrow_type):
        return "number"
    if pa.types.is_string(arrow_type) or pa.types.is_large_string(arrow_type):
        return "string"
    return str(arrow_type)


def _check_result_columns(path: str, schema) -> None:
    missing = [c for c in RESULT_COLUMNS if c not in schema.names]
    if missing:
        raise ValueError(f"{path} is not a mowr_jax result table (no column "
                         f"{', '.join(map(repr, missing))})")
    for name, want in RESULT_COLUMNS.items():
        kind = _kind(schema.field(name).type)
        if kind != want and not (want == "number" and kind == "integer"):
            raise ValueError(f"{path} is not a mowr_jax result table (column {name!r} holds "
                             f"{kind} values, not {want} values)")


def _read_verified(path: str):
    """The pyarrow table at `path`, its page checksums verified; a ValueError naming it."""
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path, page_checksum_verification=True)
    except Exception as err:  # noqa: BLE001 - any decoding failure, in one line
        text = " ".join(str(err).split())
        text = text if len(text) <= 160 else text[:157].rsplit(" ", 1)[0] + " ..."
        raise ValueError(f"{path} is not a readable parquet table ({text})") from None


def _check_against_manifest(path: str, meta: dict, manifest: str) -> None:
    """A result directory's table must be the run of its manifest: the same study digest and
    seed (a table copied in from another run is refused, naming both files)."""
    from .outdir import load_manifest

    run = load_manifest(os.path.dirname(manifest))
    for key in ("study_hash", "seed"):
        if meta.get(key) != run.get(key):
            raise ValueError(f"{path} is not the table of the run in {manifest}: its {key} is "
                             f"{meta.get(key)!r}, the manifest's {run.get(key)!r} (a table "
                             f"copied from another run?); `mowr-jax run ... --resume` rebuilds "
                             f"it from the verified parts")


def read_table(path: str) -> tuple[pd.DataFrame, dict]:
    """(table, metadata) of a result: table.parquet or the directory holding it.

    Refused with a ValueError naming the file: no table (an unfinished run says so), a file that
    is not parquet or fails its page checksums, corrupt metadata, a table without the result
    columns (RESULT_COLUMNS) or without rows."""
    if not isinstance(path, (str, os.PathLike)):
        raise ValueError(f"a result is a directory or table.parquet path, got "
                         f"{type(path).__name__} {path!r}")
    path = os.fspath(path)
    manifest = None
    if os.path.isdir(path):
        manifest = os.path.join(path, "manifest.json")
        unfinished = os.path.exists(manifest)
        path = os.path.join(path, TABLE)
        if unfinished and not os.path.exists(path):
            raise ValueError(f"no result table at {path!r}: the run is unfinished (`mowr-jax run "
                             f"... --resume` with the same --out completes it)")
    if os.path.isdir(path):
        raise ValueError(f"{path} is a directory, not a result table")
    if not os.path.isfile(path):
        raise ValueError(f"no result table at {path!r}")
    table = _read_verified(path)
    try:
        meta = json.loads((table.schema.metadata or {}).get(METADATA_KEY, b"{}"))
    except ValueError:
        meta = None
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: its mowr_jax metadata (key {METADATA_KEY.decode()!r}) is "
                         f"corrupt")
    _check_result_columns(path, table.schema)
    if manifest is not None and os.path.isfile(manifest):
        _check_against_manifest(path, meta, manifest)
    if table.num_rows == 0:
        raise ValueError(f"{path} is a result table without rows")
    frame = table.to_pandas()
    if "cell_columns" in meta:  # what summaries and figures group by
        frame.attrs["cell_columns"] = list(meta["cell_columns"])
    return frame, meta
