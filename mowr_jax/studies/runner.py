"""Run a study: cells of the grid, chunks of runs, one parquet part per finished chunk.

Layout of a result directory::

    manifest.json          study hash, seed, versions, chunk size, finished parts
    parts/part-CCCC-KKKKK.parquet          rows of chunk K of cell C, with their provenance
    parts/part-CCCC-KKKKK.parquet.sha256   its checksum (sha256sum format)
    table.parquet          all rows sorted by run_index, with the metadata (at the end)

A run's global index is ``cell * teams_per_cell + i``; its key is
``fold_in(root_key(seed), run_index)`` (``mowr_jax.random_streams.root_key``: every seed in
[0, 2^64 - 1] its own stream, ``PRNGKey(seed)`` below 2^32). A chunk is written to a temporary
file and renamed, its checksum before it (``parts.py``), and only then recorded in the manifest
(also written atomically), so a killed run leaves either a complete part or none.

Nothing is trusted that was not verified (``parts.py``): a resume, and a process joining a
multi-process run, read every part present and check its provenance (study digest, seed, chunk
size, chunk index, versions), its sha256 and its page checksums; a part of another run is
refused, naming the file, a damaged one is run again under ``--resume`` (refused, naming it,
otherwise); consolidation checks every part again. A fresh run never adopts parts: a directory
with parts and no manifest is refused. Arguments, the study and the output directory are checked
before anything is written or compiled.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from . import outdir
from .definition import Study
from .outdir import MANIFEST, atomic_write_json, check_output_dir, load_manifest
from .parts import is_part_file, part_name, provenance, write_part

__all__ = ["check_output_dir", "run_study"]
TABLE = "table.parquet"
MAX_RUNS = 2**32
"""The most runs of a study: run indices are folded into the run keys as 32-bit words."""
MAX_PARTS = 1_000_000
"""The most part files (chunks) of a run: the plan of a run holds one record per chunk."""
BYTES_PER_ROW = 100
"""A lower bound on the bytes a row takes in a part and again in the table, for the free-space
check before a run (measured: about 190 for a one-cell study of 33 columns, more with more)."""


def _versions(kernel: str = "auto") -> dict:
    """What a run's numbers depend on besides the study: the package, JAX, and the CPU time
    loop that ``kernel`` (SimConfig.kernel) takes here (the native kernel's compiler, or XLA's
    loop: they differ in the last bit, so a run is never resumed, nor its parts mixed, across
    them)."""
    import jax

    from .. import __version__
    from ..engine import native

    loop = "xla: requested (kernel='xla')" if kernel == "xla" else native.describe()
    return {"mowr_jax": __version__, "jax": jax.__version__, "time_loop": loop}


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
        # two significant digits: a slow study (a large team on the vmapped path) ran at
        # "0 runs/s" with :.0f
        msg = f"{self.done}/{self.total} runs, {rate:.2g} runs/s, ETA {eta:.0f} s"
        if self.tty:
            width = 30
            fill = int(width * self.done / max(self.total, 1))
            sys.stderr.write(f"\r[{'#' * fill}{'.' * (width - fill)}] {msg}   ")
            if self.done >= self.total:
                sys.stderr.write("\n")
        else:
            sys.stderr.write(msg + "\n")
        sys.stderr.flush()


def _manifest(study: Study, chunk_size: int, kernel: str = "auto") -> dict:
    return {"study": study.name, "study_hash": study.digest(), "seed": study.seed,
            "teams_per_cell": study.teams_per_cell, "chunk_size": chunk_size,
            "versions": _versions(kernel), "finished": []}


class _Plan:
    """The chunks of a study: ``chunks`` [(name, cell, chunk, first run, rows)] in (cell,
    chunk) order, which of them are this process's, and each part's expected provenance."""

    def __init__(self, study: Study, manifest: dict, process_index: int, process_count: int):
        T, size = study.teams_per_cell, manifest["chunk_size"]
        self.n_cells, self.n_chunks = len(study.cells()), -(-T // size)
        self.chunks = [(part_name(c, k), c, k, c * T + k * size, min(size, T - k * size))
                       for c in range(self.n_cells) for k in range(self.n_chunks)]
        self.mine = {ch[0] for g, ch in enumerate(self.chunks)
                     if g % process_count == process_index}
        self.single = process_count == 1
        self.expected = {name: provenance(manifest, c, k, first, n)
                         for name, c, k, first, n in self.chunks}


def _check_call(study: Study, chunk_size, devices, process_index, process_count) -> None:
    """The arguments of run_study, before anything is written or compiled."""
    import jax

    from ..random_streams import check_seed

    if not isinstance(study, Study):
        raise ValueError(f"study must be a mowr_jax.studies.Study (load_study(name or path)), "
                         f"got {type(study).__name__}")
    check_seed(study.seed, f"study {study.name!r}: seed")
    for name, value in (("process_index", process_index), ("process_count", process_count)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ValueError(f"{name} must be an integer, got {value!r}")
    if not 0 <= process_index < process_count:
        raise ValueError(f"process_index must be in 0..{process_count - 1}, got {process_index}")
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise ValueError(f"chunk_size must be an integer >= 1, got {chunk_size!r}")
    runs = len(study.cells()) * study.teams_per_cell
    if runs > MAX_RUNS:
        raise ValueError(f"study {study.name!r}: {len(study.cells())} cells x "
                         f"{study.teams_per_cell} teams_per_cell (--teams) = {runs} runs; at "
                         f"most {MAX_RUNS} (2^32: a run's index is folded into its 32-bit key)")
    parts = len(study.cells()) * -(-study.teams_per_cell // chunk_size)
    if parts > MAX_PARTS:
        raise ValueError(f"study {study.name!r}: {parts} part files of chunk_size (--chunk-size) "
                         f"{chunk_size}; at most {MAX_PARTS}: give a larger chunk size")
    available = len(jax.local_devices())
    if isinstance(devices, bool) or not isinstance(devices, int) or \
            not 1 <= devices <= available:
        raise ValueError(f"devices (--devices) must be between 1 and the {available} local "
                         f"devices, got {devices!r}")


def _check_study(study: Study) -> None:
    """Study.check, then every random factor traced once on each cell's base team (nothing is
    compiled): a builder or factor that raises, returns something that is not the team it was
    given (another type, structure, shape or dtype) or records what is not a scalar column of
    its own is refused in one line naming the cell and the factor, before anything is written.
    A grid value given twice (two cells alike) is refused too."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from ..engine.simulate import cast_floats
    from ..engine.team import Team
    from .catalog import user_error
    from .definition import _show
    from .factors import key_id
    from .table import RESERVED, cell_columns

    try:
        study.check()
    except ValueError:
        raise
    except Exception as err:  # noqa: BLE001 - user code (a builder, a factor's check)
        raise ValueError(f"Study {study.name}: building a cell's team failed: "
                         f"{user_error(err)}") from None
    key = jax.random.PRNGKey(0)
    for cell in study.cells():
        owner = f"Study {study.name}, cell {_show(cell)}"
        team = cast_floats(study.base_team(cell).team, jnp.float32)
        taken = (set(RESERVED) - {"disturbance_omega"}) | set(cell_columns(study, cell)) | \
            {"controller"}  # rows_frame keeps the engine's disturbance_omega, not a record
        for factor in study.cell_factors(cell):
            what = f"{owner}: random factor {factor.name!r}"
            _check_shape(factor, team, what)
            try:
                new, record = eqx.filter_eval_shape(
                    factor.sample, jax.random.fold_in(key, key_id(factor.name)), team)
            except Exception as err:  # noqa: BLE001 - any failure of user code
                raise ValueError(f"{what} fails on the cell's team: {user_error(err)}") from None
            problem = _changed(team, new, Team)
            if problem:
                raise ValueError(f"{what}: its apply must return the team it is given with "
                                 f"new values, {problem}")
            if not isinstance(record, dict):
                raise ValueError(f"{what}: its record must return a dict of column name -> "
                                 f"scalar, got {type(record).__name__}")
            for column, value in record.items():
                if not isinstance(column, str) or column in taken:
                    raise ValueError(f"{what} records the column {column!r}, a name the table "
                                     f"already uses; rename it")
                if getattr(value, "shape", None) != ():
                    raise ValueError(f"{what} records {column!r} with shape "
                                     f"{getattr(value, 'shape', type(value).__name__)}; a "
                                     f"recorded value must be a scalar")
                taken.add(column)
            team = new
        for factor in study.cell_factors(cell):  # summaries of the final team (sampling.py)
            for column in eqx.filter_eval_shape(factor.record_final, team):
                if column in taken:
                    raise ValueError(f"{owner}: random factor {factor.name!r} records the "
                                     f"column {column!r}, a name the table already uses; "
                                     f"rename it")
                taken.add(column)


def _check_shape(factor, team, what: str) -> None:
    """A RandomFactor's shape: a tuple of whole numbers >= 0 (a negative size passes tracing and
    fails only when compiling)."""
    from .catalog import user_error
    from .factors import RandomFactor

    if not isinstance(factor, RandomFactor):
        return
    try:
        shape = factor.shape(team) if callable(factor.shape) else factor.shape
    except Exception as err:  # noqa: BLE001 - user code
        raise ValueError(f"{what}: its shape function fails: {user_error(err)}") from None
    if not isinstance(shape, (tuple, list)) or not all(
            isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n >= 0
            for n in shape):
        raise ValueError(f"{what}: its shape must be a tuple of whole numbers >= 0, got "
                         f"{shape!r}")


def _changed(team, new, team_type) -> str | None:
    """What makes `new` not a team like `team` (same type, structure, shapes, dtypes)."""
    import jax

    if isinstance(new, jax.ShapeDtypeStruct):
        return f"got an array of shape {tuple(new.shape)}"
    if not isinstance(new, team_type):
        return f"got {type(new).__name__}"
    old_leaves, old_tree = jax.tree_util.tree_flatten_with_path(team)
    new_leaves, new_tree = jax.tree_util.tree_flatten_with_path(new)
    if old_tree != new_tree:
        return "got a team of another structure"
    for (path, a), (_, b) in zip(old_leaves, new_leaves):
        shape_a, shape_b = getattr(a, "shape", ()), getattr(b, "shape", ())
        dtype_a, dtype_b = getattr(a, "dtype", None), getattr(b, "dtype", None)
        if shape_a != shape_b or dtype_a != dtype_b:
            where = "team" + jax.tree_util.keystr(path)
            return (f"got {where} of shape {tuple(shape_b)} {dtype_b}, the team's is "
                    f"{tuple(shape_a)} {dtype_a}")
    return None


def _resumable(old: dict, fresh: dict) -> None:
    for key, what in (("seed", "the seed"), ("versions", "the package, JAX or time-loop version"),
                      ("chunk_size", "the chunk size"), ("study_hash", "the study definition")):
        if old.get(key) != fresh[key]:
            raise ValueError(f"--resume refused: {what} changed since this run started "
                             f"({old.get(key)!r} then, {fresh[key]!r} now); use a new --out or "
                             f"the original settings")


def _start(out_dir: str, fresh: dict, resume: bool, process_count: int) -> dict | str:
    """The manifest this run continues, or the path of the table if the identical run is
    already complete; refuses what it must not continue (module docstring)."""
    folder = os.path.join(out_dir, "parts")
    _check_entries(out_dir)
    # parts listed before the manifest is read: a process of a multi-process run writes the
    # manifest before its first part, so a part seen here means a manifest to be read next
    parts = sorted(e for e in os.listdir(folder) if is_part_file(e)) \
        if os.path.isdir(folder) else []
    old = load_manifest(out_dir)
    if resume:
        if old is not None:
            _resumable(old, fresh)
        return old or fresh
    if old is None:
        if parts:
            raise ValueError(f"{out_dir!r} holds part files (e.g. {os.path.join(folder, parts[0])}"
                             f") but no {MANIFEST}: a new run never adopts them; use a new --out,"
                             f" or --resume to continue from them once verified")
        return fresh
    same = all(old.get(k) == fresh[k] for k in ("study_hash", "seed", "versions", "chunk_size"))
    table = os.path.join(out_dir, TABLE)
    if same and os.path.exists(table):  # the identical run is complete: nothing to do
        _check_complete_table(table, fresh)
        return table
    if not (same and process_count > 1):  # the processes of one run join its manifest
        raise ValueError(f"{out_dir!r} already holds {'an unfinished' if same else 'another'}"
                         f" run; use --resume to continue it or a new --out")
    return old


def _check_complete_table(table: str, fresh: dict) -> None:
    """The table of a complete run is trusted only if it is this run's: readable, its page
    checksums intact, its metadata naming this study, seed and chunk size."""
    from .table import read_table

    try:
        _, meta = read_table(table)
    except ValueError as err:
        raise ValueError(f"{err}; rerun with --resume to rebuild {TABLE} from the verified "
                         f"parts") from None
    for key in ("study_hash", "seed", "chunk_size"):
        if meta.get(key) != fresh[key]:
            raise ValueError(f"{table} belongs to another run: its {key} is {meta.get(key)!r}, "
                             f"this run's is {fresh[key]!r}; rerun with --resume to rebuild it "
                             f"from the verified parts, or use a new --out")


def _check_entries(out_dir: str) -> None:
    """What the run will write must be a file where it is one: table.parquet, and every part
    and checksum file, is not a directory (refused naming it, before anything is computed)."""
    folder = os.path.join(out_dir, "parts")
    paths = [os.path.join(out_dir, TABLE), os.path.join(out_dir, MANIFEST)]
    if os.path.isdir(folder):
        paths += [os.path.join(folder, e) for e in sorted(os.listdir(folder))]
    for path in paths:
        if os.path.isdir(path) and path != os.path.join(out_dir, MANIFEST):
            raise ValueError(f"{path} is a directory, where the run writes a file; remove it "
                             f"or use a new --out")


def _write_failed(path: str, err: OSError) -> ValueError:
    return ValueError(f"writing {path} failed ({outdir.os_problem(err)}); every finished chunk is kept: "
                      f"fix that and rerun with --resume to continue")


def _say(quiet: bool):
    return (lambda msg: None) if quiet else (lambda msg: sys.stderr.write(msg + "\n"))


def run_study(study: Study, out_dir: str, *, chunk_size: int = 2048, devices: int = 1,
              resume: bool = False, quiet: bool = False, process_index: int = 0,
              process_count: int = 1, kernel: str = "auto") -> str | None:
    """Run every cell of `study` into `out_dir`; returns the path of table.parquet.

    ``kernel``: the CPU time loop (SimConfig.kernel: 'auto', 'native' or 'xla'); recorded with
    the run's versions, so a run is continued only on the loop it started on.

    Multi-process (``process_count > 1``, e.g. under ``jax.distributed``): the study's chunks
    are numbered in (cell, chunk) order and process ``p`` runs chunk ``g`` iff
    ``g % process_count == p``; every process writes its own part files into the shared
    `out_dir` (so they need one file system). A part is finished when its file exists (parts are
    renamed into place only when complete); the process that finishes last finds every part
    present and writes table.parquet, the others return None. Rows do not depend on the split.

    Refused with a one-line ValueError, before anything is written or compiled: a seed outside
    [0, 2^64 - 1], more devices than jax has, an output directory that cannot be written or
    lacks the space, a corrupt manifest, a part of another run (named), parts without a
    manifest unless `resume`, a damaged part unless `resume` (which runs its chunk again). A
    write that fails mid-run (a full disk) says that `resume` continues.
    """
    from .parts import scan_parts

    if not isinstance(out_dir, (str, os.PathLike)) or not os.fspath(out_dir):
        raise ValueError(f"out_dir (--out) must be a directory path, got {out_dir!r}")
    out_dir = os.fspath(out_dir)
    _check_call(study, chunk_size, devices, process_index, process_count)
    _check_study(study)  # every cell's team builds and every factor applies: before compiling
    say = _say(quiet)
    from .._checks import check_choice
    from ..engine.config import KERNELS

    check_choice("kernel (--kernel)", kernel, KERNELS)
    fresh = _manifest(study, chunk_size, kernel)
    plan = _Plan(study, fresh, process_index, process_count)
    created = check_output_dir(out_dir)
    try:
        manifest = _start(out_dir, fresh, resume, process_count)
        if isinstance(manifest, str):
            say(f"{out_dir}: this run is already complete")
            return manifest
        folder = os.path.join(out_dir, "parts")
        finished = scan_parts(folder, plan.expected, repair=resume, warn=say)
        rows = sum(n for name, *_, n in plan.chunks if name in plan.mine and name not in finished)
        check_output_dir(out_dir, need_bytes=BYTES_PER_ROW * (rows + study.teams_per_cell
                                                              * plan.n_cells))
        os.makedirs(folder, exist_ok=True)
        atomic_write_json(os.path.join(out_dir, MANIFEST), manifest)
    except OSError as err:  # the run has not started: nothing to resume
        outdir.remove_created(created)
        where = f" {err.filename}" if err.filename else ""
        raise ValueError(f"--out {out_dir!r} cannot be written ({outdir.os_problem(err)}"
                         f"{where})") from None
    except BaseException:
        outdir.remove_created(created)
        raise
    manifest_path = os.path.join(out_dir, MANIFEST)
    started_here = plan.single and not finished and manifest is fresh
    try:
        _run_chunks(study, out_dir, manifest, plan, finished, devices, quiet, kernel)
    except BaseException:
        # a run that stops before its first part is written did not start: leave no manifest
        # (and no directory) of it behind
        if started_here and not any(is_part_file(e) for e in os.listdir(folder)):
            from .parts import remove_quietly

            remove_quietly(manifest_path)
            outdir.remove_created([folder, *created])
        raise
    present = set(os.listdir(folder))
    if any(name not in present for name, *_ in plan.chunks):  # other processes still run
        say(f"process {process_index} of {process_count}: its chunks are done; the last "
            f"process to finish writes {TABLE}")
        return None
    from .table import write_table

    try:
        return write_table(out_dir, study, manifest, plan.expected)
    except OSError as err:
        raise _write_failed(os.path.join(out_dir, TABLE), err) from None


def _run_chunks(study: Study, out_dir: str, manifest: dict, plan: _Plan, finished: set,
                devices: int, quiet: bool, kernel: str = "auto") -> None:
    """Simulate this process's unfinished chunks, one in flight while the previous is written."""
    import jax
    import jax.numpy as jnp

    from ..engine import simulate_async
    from ..engine.simulate import cast_floats
    from ..random_streams import root_key
    from .sampling import perturb_batch
    from .table import rows_frame

    cells = study.cells()
    progress = Progress(sum(n for name, *_, n in plan.chunks if name in plan.mine), quiet)
    root = root_key(study.seed)
    done_before, in_flight = 0, None
    folder = os.path.join(out_dir, "parts")

    def finish(name, cell, index, teams_sampled, collect):
        frame = rows_frame(study, cells[cell], index, *teams_sampled, collect())
        try:
            write_part(folder, name, frame, plan.expected[name])
            if plan.single:  # informational (the part files are the record)
                manifest["finished"] = sorted(set(manifest["finished"]) | {name})
                atomic_write_json(os.path.join(out_dir, MANIFEST), manifest)
        except OSError as err:
            raise _write_failed(os.path.join(folder, name), err) from None
        progress.update(len(index), done_before)

    for c in range(plan.n_cells):
        mine = [ch for ch in plan.chunks if ch[1] == c and ch[0] in plan.mine]
        if not mine:
            continue
        built = study.base_team(cells[c])
        # float32 whatever the process's x64 setting: the draws (and so the rows) must not
        # depend on it
        base = cast_floats(built.team, jnp.float32)
        cfg = study.cell_config(cells[c], built, chunk_size=manifest["chunk_size"],
                                kernel=kernel)
        factors = study.cell_factors(cells[c])
        for name, _, _, first, n in mine:
            if name in finished:
                progress.update(n)
                done_before += n
                continue
            index = first + np.arange(n)
            keys = jax.vmap(lambda i: jax.random.fold_in(root, i))(index)
            try:
                teams, sampled = perturb_batch(base, keys, factors)
            except Exception as err:  # noqa: BLE001 - the study's factors are user code
                from .catalog import user_error

                raise ValueError(f"Study {study.name}: drawing the random factors of cell {c} "
                                 f"failed: {user_error(err)}") from None
            collect = simulate_async(teams, cfg, devices=devices, invalid="status")
            # write the previous chunk while this one computes (one chunk in flight)
            if in_flight is not None:
                finish(*in_flight)
            in_flight = (name, c, index, jax.device_get((teams, sampled)), collect)
    if in_flight is not None:
        finish(*in_flight)
