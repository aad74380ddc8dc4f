"""Part files of a result directory: what each belongs to, its checksum, its verification.

A part ``parts/part-CCCC-KKKKK.parquet`` holds the rows of chunk K of cell C. Three things make
it trustworthy:

- **provenance**: the parquet key-value metadata key ``mowr_jax_part`` of the file, a JSON object
  ``{format, study, study_hash, seed, teams_per_cell, chunk_size, cell, chunk, first_run, rows,
  versions}`` (see :func:`provenance`); a part whose values differ from those of the run reading
  it belongs to another run (another seed, study, chunk size or version, or renamed);
- **page checksums**: parquet's own CRC32 of every data page (``write_page_checksum``), checked
  on every read (``page_checksum_verification``);
- **a sha256 of the whole file** in the sidecar ``part-CCCC-KKKKK.parquet.sha256``, in
  ``sha256sum`` format (``cd parts && sha256sum -c *.sha256`` checks a directory by hand).

A part is written to a temporary file, its sidecar written and renamed into place first, then
the part renamed: a part that is visible is complete and its checksum is already there (a crash
between the two renames leaves a sidecar without a part, or a stale one, which fails the check,
so the chunk is run again). Each process writes only its own chunks' parts and sidecars, so
this holds for concurrent writers on one shared file system.
"""

from __future__ import annotations

import hashlib
import json
import os
import re

import numpy as np

from .outdir import temporary

PART_KEY = b"mowr_jax_part"
FORMAT = 1
SUFFIX = ".sha256"
CHECKED = ("format", "seed", "chunk_size", "teams_per_cell", "versions", "study_hash", "cell",
           "chunk", "first_run", "rows")
"""The provenance fields that must equal the reading run's, the most telling first (the study
digest covers the seed and the team count too; ``study``, the name, is informational)."""
_NAME = re.compile(r"part-\d+-\d+\.parquet")


class PartError(ValueError):
    """A part that cannot be used: ``foreign`` if it belongs to another run (always refused),
    else damaged (its chunk can be run again)."""

    def __init__(self, path: str, problem: str, foreign: bool):
        self.path, self.problem, self.foreign = path, problem, foreign
        hint = "remove it or use a new --out" if foreign else \
            "run again with --resume to recompute its chunk"
        super().__init__(f"part file {path} {problem}; {hint}")


def part_name(cell: int, chunk: int) -> str:
    return f"part-{cell:04d}-{chunk:05d}.parquet"


def is_part_file(entry: str) -> bool:
    """A part's file name (not a temporary file, not a sidecar)."""
    return entry.endswith(".parquet") and ".tmp-" not in entry


def provenance(manifest: dict, cell: int, chunk: int, first_run: int, rows: int) -> dict:
    """What the part of chunk `chunk` of cell `cell` belongs to (its ``mowr_jax_part``)."""
    return {"format": FORMAT, "study": manifest["study"], "study_hash": manifest["study_hash"],
            "seed": manifest["seed"], "teams_per_cell": manifest["teams_per_cell"],
            "chunk_size": manifest["chunk_size"], "versions": manifest["versions"],
            "cell": cell, "chunk": chunk, "first_run": first_run, "rows": rows}


def _write_bytes(path: str, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def remove_quietly(*paths: str) -> None:
    for path in paths:
        try:
            os.remove(path)
        except OSError:
            pass


def write_part(folder: str, name: str, frame, prov: dict) -> str:
    """Write `frame` as part `name` of `folder` with its provenance, page checksums and sha256
    sidecar (module docstring); returns the sha256. Nothing is left behind on failure."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(frame, preserve_index=False)
    meta = {**(table.schema.metadata or {}), PART_KEY: json.dumps(prov, sort_keys=True).encode()}
    sink = pa.BufferOutputStream()
    pq.write_table(table.replace_schema_metadata(meta), sink, write_page_checksum=True)
    data = sink.getvalue().to_pybytes()
    digest = hashlib.sha256(data).hexdigest()
    path = os.path.join(folder, name)
    tmp, tmp_sum = temporary(path), temporary(path + SUFFIX)
    try:
        _write_bytes(tmp, data)
        _write_bytes(tmp_sum, f"{digest}  {name}\n".encode())
        os.replace(tmp_sum, path + SUFFIX)
        os.replace(tmp, path)
    except BaseException:
        remove_quietly(tmp, tmp_sum)
        raise
    return digest


def _recorded_sha256(path: str) -> str | None:
    try:
        with open(path + SUFFIX) as f:
            words = f.read(200).split()
    except (OSError, UnicodeDecodeError):
        return None
    return words[0].lower() if words and re.fullmatch(r"[0-9a-fA-F]{64}", words[0]) else None


def _short(err: Exception) -> str:
    return " ".join(str(err).split())[:160]


def _check_provenance(path: str, meta, expected: dict) -> None:
    raw = (meta.metadata or {}).get(PART_KEY)
    if raw is None:
        raise PartError(path, "carries no mowr_jax provenance (metadata key 'mowr_jax_part'): "
                              "it was not written by this run", True)
    try:
        prov = json.loads(raw)
    except ValueError:
        prov = None
    if not isinstance(prov, dict):
        raise PartError(path, "has unreadable provenance metadata", False)
    for key in CHECKED:
        if prov.get(key) != expected[key]:
            raise PartError(path, f"belongs to another run: its {key} is {prov.get(key)!r}, "
                                  f"this run's is {expected[key]!r}", True)


def read_part(folder: str, name: str, expected: dict):
    """(the verified rows as a pyarrow Table, the file's sha256) of part `name`, or a
    PartError naming the file:
    foreign (provenance differs from `expected`) or damaged (unreadable, no or wrong sha256,
    a page failing its CRC, rows other than its chunk's)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = os.path.join(folder, name)
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as err:
        raise PartError(path, f"cannot be read ({err.strerror})", False) from None
    try:
        meta = pq.read_metadata(pa.BufferReader(data))
    except Exception as err:  # noqa: BLE001 - any decoding failure: a damaged file
        raise PartError(path, f"is not a readable parquet file ({_short(err)})", False) from None
    _check_provenance(path, meta, expected)
    recorded = _recorded_sha256(path)
    if recorded is None:
        raise PartError(path, f"has no valid checksum file {name}{SUFFIX}", False)
    digest = hashlib.sha256(data).hexdigest()
    if digest != recorded:
        raise PartError(path, "fails its sha256 checksum (changed after it was written)", False)
    try:
        table = pq.read_table(pa.BufferReader(data), page_checksum_verification=True)
        index = table.column("run_index").to_numpy()
    except Exception as err:  # noqa: BLE001
        raise PartError(path, f"cannot be decoded ({_short(err)})", False) from None
    first, rows = expected["first_run"], expected["rows"]
    if not np.array_equal(index, np.arange(first, first + rows)):
        raise PartError(path, f"does not hold runs {first}..{first + rows - 1}", False)
    return table, digest


def scan_parts(folder: str, expected: dict[str, dict], *, repair: bool, warn) -> set[str]:
    """The names of the verified parts in `folder`. A parquet file that is not an expected part,
    or a foreign part, raises; a damaged one raises too unless `repair` (then `warn` is told and
    it is left out, so its chunk runs again). Temporary files and sidecars are not parts."""
    good = set()
    if not os.path.isdir(folder):
        return good
    for entry in sorted(os.listdir(folder)):
        if not is_part_file(entry):
            continue
        if entry not in expected:
            what = "is not a part of this run (its name is no chunk of this study)" \
                if _NAME.fullmatch(entry) else "is not a part file of a mowr_jax run"
            raise PartError(os.path.join(folder, entry), what, True)
        try:
            read_part(folder, entry, expected[entry])
        except PartError as err:
            if err.foreign or not repair:
                raise
            warn(f"part file {err.path} {err.problem}: its chunk is run again")
            continue
        good.add(entry)
    return good
