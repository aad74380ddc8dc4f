"""Run a study: cells of the grid, chunks of runs, one parquet part per finished chunk.

Layout of a result directory::

    manifest.json          study hash, seed, versions, chunk size, finished parts
    parts/part-CCCC-KKKKK.parquet   rows of chunk K of cell C (written atomically)
    table.parquet          all rows sorted by run_index, with the metadata (at the end)

A run's global index is ``cell * teams_per_cell + i``; its key is
``fold_in(PRNGKey(seed), run_index)``. A chunk is written to a temporary file and renamed, and
only then recorded in the manifest (also written atomically), so a killed run leaves either a
complete part or none; ``resume`` skips exactly the recorded, readable parts.
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

from .definition import Study

MANIFEST = "manifest.json"
TABLE = "table.parquet"


def _atomic_write_json(path: str, data: dict) -> None:
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(data, f, indent=1, sort_keys=True)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _versions() -> dict:
    import jax

    from .. import __version__

    return {"mowr_jax": __version__, "jax": jax.__version__}


class Progress:
    """Runs done / total, runs/s, ETA on stderr: a bar on a terminal, plain lines otherwise."""

    def __init__(self, total: int, quiet: bool, every_s: float = 5.0):
        self.total, self.quiet, self.every_s = total, quiet, every_s
        self.done, self.t0, self.last = 0, time.perf_counter(), 0.0
        self.tty = sys.stderr.isatty()

    def update(self, n: int, done_before: int = 0) -> None:
        self.done += n
        if self.quiet:
            return
        now = time.perf_counter()
        if not self.tty and now - self.last < self.every_s and self.done < self.total:
            return
        self.last = now
        rate = (self.done - done_before) / max(now - self.t0, 1e-9)
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        msg = f"{self.done}/{self.total} runs, {rate:.0f} runs/s, ETA {eta:.0f} s"
        if self.tty:
            width = 30
            fill = int(width * self.done / max(self.total, 1))
            sys.stderr.write(f"\r[{'#' * fill}{'.' * (width - fill)}] {msg}   ")
            if self.done >= self.total:
                sys.stderr.write("\n")
        else:
            sys.stderr.write(msg + "\n")
        sys.stderr.flush()


def check_output_dir(out_dir: str) -> None:
    os.makedirs(os.path.join(out_dir, "parts"), exist_ok=True)
    probe = os.path.join(out_dir, f".write-test-{os.getpid()}")
    try:
        with open(probe, "w") as f:
            f.write("ok")
        os.remove(probe)
    except OSError as err:
        raise ValueError(f"--out {out_dir!r} is not writable ({err.strerror})") from None


def _manifest(study: Study, chunk_size: int) -> dict:
    return {"study": study.name, "study_hash": study.digest(), "seed": study.seed,
            "teams_per_cell": study.teams_per_cell, "chunk_size": chunk_size,
            "versions": _versions(), "finished": []}


def _load_for_resume(out_dir: str, fresh: dict) -> dict:
    path = os.path.join(out_dir, MANIFEST)
    if not os.path.exists(path):
        return fresh
    with open(path) as f:
        old = json.load(f)
    for key, what in (("seed", "the seed"), ("versions", "the package or JAX version"),
                      ("chunk_size", "the chunk size"), ("study_hash", "the study definition")):
        if old.get(key) != fresh[key]:
            raise ValueError(f"--resume refused: {what} changed since this run started "
                             f"({old.get(key)!r} then, {fresh[key]!r} now); use a new --out or "
                             f"the original settings")
    return old


def _part_ok(path: str) -> bool:
    try:
        import pyarrow.parquet as pq

        pq.read_metadata(path)
        return True
    except Exception:
        return False


def run_study(study: Study, out_dir: str, *, chunk_size: int = 2048, devices: int = 1,
              resume: bool = False, quiet: bool = False, process_index: int = 0,
              process_count: int = 1) -> str | None:
    """Run every cell of `study` into `out_dir`; returns the path of table.parquet.

    Multi-process (``process_count > 1``, e.g. under ``jax.distributed``): the study's chunks
    are numbered in (cell, chunk) order and process ``p`` runs chunk ``g`` iff
    ``g % process_count == p``; every process writes its own part files into the shared
    `out_dir` (so they need one file system). A part is finished when its file exists (parts are
    renamed into place only when complete); the process that finishes last finds every part
    present and writes table.parquet, the others return None. Rows do not depend on the split.
    """
    if not 0 <= process_index < process_count:
        raise ValueError(f"process_index must be in 0..{process_count - 1}, got {process_index}")
    import jax
    import jax.numpy as jnp

    from ..engine import simulate_async
    from ..engine.simulate import cast_floats
    from .sampling import perturb_batch
    from .table import rows_frame, write_table

    study.check()  # every cell's base team builds and every factor applies: before compiling
    check_output_dir(out_dir)
    manifest = _manifest(study, chunk_size)
    if resume:
        manifest = _load_for_resume(out_dir, manifest)
    elif os.path.exists(os.path.join(out_dir, MANIFEST)):
        with open(os.path.join(out_dir, MANIFEST)) as f:
            old = json.load(f)
        same = all(old.get(k) == manifest[k] for k in ("study_hash", "seed", "versions",
                                                       "chunk_size"))
        table = os.path.join(out_dir, TABLE)
        if same and os.path.exists(table):  # the identical run is complete: nothing to do
            if not quiet:
                sys.stderr.write(f"{out_dir}: this run is already complete\n")
            return table
        if not (same and process_count > 1):  # the processes of one run join its manifest
            raise ValueError(f"{out_dir!r} already holds {'an unfinished' if same else 'another'}"
                             f" run; use --resume to continue it or a new --out")
        manifest = old
    _atomic_write_json(os.path.join(out_dir, MANIFEST), manifest)
    finished = _finished_parts(out_dir)

    cells = study.cells()
    T = study.teams_per_cell
    total = len(cells) * T
    progress = Progress(total, quiet)
    root = jax.random.PRNGKey(study.seed)
    done_before = 0
    in_flight = None

    def finish(name, cell, index, teams_sampled, collect):
        frame = rows_frame(study, cell, index, *teams_sampled, collect())
        path = os.path.join(out_dir, "parts", name)
        tmp = f"{path}.tmp-{os.getpid()}"
        frame.to_parquet(tmp, index=False)
        os.replace(tmp, path)
        if process_count == 1:  # informational (the part files are the record)
            manifest["finished"] = sorted(set(manifest["finished"]) | {name})
            _atomic_write_json(os.path.join(out_dir, MANIFEST), manifest)
        progress.update(len(index), done_before)

    n_chunks = -(-T // chunk_size)
    mine = lambda c, k: (c * n_chunks + k) % process_count == process_index
    progress.total = sum(min(chunk_size, T - k * chunk_size) for c in range(len(cells))
                         for k in range(n_chunks) if mine(c, k))
    for c, cell in enumerate(cells):
        if not any(mine(c, k) for k in range(n_chunks)):
            continue
        built = study.base_team(cell)
        # float32 whatever the process's x64 setting: the draws (and so the rows) must not
        # depend on it
        base = cast_floats(built.team, jnp.float32)
        cfg = study.cell_config(cell, built, chunk_size=chunk_size)
        factors = study.cell_factors(cell)
        for k, start in enumerate(range(0, T, chunk_size)):
            name = f"part-{c:04d}-{k:05d}.parquet"
            n = min(chunk_size, T - start)
            if not mine(c, k):
                continue
            if name in finished:
                progress.update(n)
                done_before += n
                continue
            index = c * T + start + np.arange(n)
            keys = jax.vmap(lambda i: jax.random.fold_in(root, i))(index)
            teams, sampled = perturb_batch(base, keys, factors)
            collect = simulate_async(teams, cfg, devices=devices)
            # write the previous chunk while this one computes (one chunk in flight)
            if in_flight is not None:
                finish(*in_flight)
            in_flight = (name, cell, index, jax.device_get((teams, sampled)), collect)
    if in_flight is not None:
        finish(*in_flight)
    expected = [f"part-{c:04d}-{k:05d}.parquet" for c in range(len(cells))
                for k in range(n_chunks)]
    finished = _finished_parts(out_dir)
    if any(name not in finished for name in expected):  # other processes are still running
        if not quiet:
            sys.stderr.write(f"process {process_index} of {process_count}: its chunks are done; "
                             f"the last process to finish writes {TABLE}\n")
        return None
    return write_table(out_dir, study, manifest, expected)


def _finished_parts(out_dir: str) -> set[str]:
    """Names of the complete part files in `out_dir` (temporary files are never trusted)."""
    folder = os.path.join(out_dir, "parts")
    return {p for p in os.listdir(folder) if p.startswith("part-") and p.endswith(".parquet")
            and _part_ok(os.path.join(folder, p))}
