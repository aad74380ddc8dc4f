"""Fault injection (issue 11 §5): every fault ends in a clear error or a correct result.

Classes: provenance of part files (a part of another seed, study or chunk, a fresh run never
adopting parts), integrity (a flipped byte in a data page, truncated and empty parts, a missing
checksum; ``--resume`` reruns the chunk, consolidation without it refuses), corrupt manifests,
an ``--out`` that cannot be written (an existing file, /proc, /sys, a read-only or full tmpfs,
a disk that fills mid-run), seeds (range, distinct streams), bad gains files, ``summarize`` /
``plot`` on what is not a result table, ``--devices`` beyond what the platform gives, a study
file that exits.

Every test asserts the exit code, that the one-line message names the problem and the file or
flag, and what the directory holds afterwards (unchanged after a refusal, no ``*.tmp-*``).
The CLI runs in this process (``mowr_jax.cli.main``) except where the point is the process
itself (a hang before jax starts). The study is one cell of 6 teams, 0.05 s, chunks of 2.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from mowr_jax.cli import main
from mowr_jax.studies import load_study, read_table, run_study

TINY = textwrap.dedent('''
    import math
    from mowr_jax.randomize.distributions import Normal, RelativeError, Uniform
    from mowr_jax.studies import Study
    STUDY = Study(
        name="tiny", description="fault-injection study",
        grid={"example": (2,), "controller": ("super_twisting",),
              "scenario": ("noise_disturbance",)},
        random={"noise_scale": Uniform(0.5, NOISE_HI), "disturbance_phase": Uniform(0, 2 * math.pi),
                "param_error": RelativeError(0.1), "x0_offset": Normal(0.0, 0.1)},
        teams_per_cell=6, horizon=0.05, Ts=1e-3, seed=3)
''')
CHUNK = ["--chunk-size", "2", "--devices", "1"]
PARTS = [f"part-0000-{k:05d}.parquet" for k in range(3)]


# ------------------------------------------------------------------ helpers
def cli(argv):
    """(exit code, stdout, stderr) of the CLI run in this process."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:  # argparse errors
            code = exc.code
    return code, out.getvalue(), err.getvalue()


def one_error(err: str) -> str:
    """The single error line of stderr (progress lines aside), no traceback."""
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def snapshot(root) -> dict:
    """relative path -> bytes of every file under root (or {} if it does not exist)."""
    out = {}
    for folder, _, names in os.walk(root):
        for name in names:
            path = os.path.join(folder, name)
            with open(path, "rb") as f:
                out[os.path.relpath(path, root)] = f.read()
    return out


def assert_no_stray(root) -> None:
    stray = [p for p in snapshot(root) if ".tmp-" in p or ".write-test" in p]
    assert not stray, stray


def copy_run(src, dst, *, table: bool = False, manifest: bool = True) -> str:
    shutil.copytree(src, dst)
    if not table:
        os.remove(os.path.join(dst, "table.parquet"))
    if not manifest:
        os.remove(os.path.join(dst, "manifest.json"))
    return str(dst)


def flip_in_data_page(path, column: str = "iae") -> None:
    """Flip one byte near the end of `column`'s chunk (inside its last data page: the footer and
    the page headers stay intact)."""
    meta = pq.read_metadata(path)
    names = [meta.schema.column(i).name for i in range(meta.num_columns)]
    chunk = meta.row_group(0).column(names.index(column))
    start = chunk.dictionary_page_offset if chunk.has_dictionary_page else \
        chunk.data_page_offset
    at = start + chunk.total_compressed_size - 2  # the end of the chunk: page data
    data = bytearray(open(path, "rb").read())
    data[at] ^= 0x10
    open(path, "wb").write(bytes(data))


def rehash(path) -> None:
    digest = hashlib.sha256(open(path, "rb").read()).hexdigest()
    open(path + ".sha256", "w").write(f"{digest}  {os.path.basename(path)}\n")


def sidecar_ok(path) -> bool:
    return open(path + ".sha256").read().split()[0] == \
        hashlib.sha256(open(path, "rb").read()).hexdigest()


@contextlib.contextmanager
def tmpfs(path, options: str):
    """A tmpfs mounted at `path` (skipped where this machine does not allow mounting one)."""
    os.makedirs(path, exist_ok=True)
    try:
        proc = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)],
                              capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as err:
        pytest.skip(f"cannot mount a tmpfs here ({err})")
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({proc.stderr.strip() or proc.returncode})")
    try:
        yield str(path)
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True, timeout=30)


# ------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The study file and a variant (another study: another random range, same program)."""
    root = tmp_path_factory.mktemp("studies")
    (root / "tiny.py").write_text(TINY.replace("NOISE_HI", "1.5"))
    (root / "other.py").write_text(TINY.replace("NOISE_HI", "2.0"))
    return {"tiny": str(root / "tiny.py"), "other": str(root / "other.py")}


@pytest.fixture(scope="module")
def runs(files, tmp_path_factory):
    """Complete result directories: the reference, another seed, another study."""
    root = tmp_path_factory.mktemp("runs")
    study = load_study(files["tiny"])
    out = {}
    for name, s in (("ref", study), ("seed4", study.with_overrides(seed=4)),
                    ("other", load_study(files["other"]))):
        out[name] = run_study(s, str(root / name), chunk_size=2, quiet=True)[:-len(
            "/table.parquet")]
    out["table"] = read_table(out["ref"])[0]
    return out


@pytest.fixture
def no_simulation(monkeypatch):
    """Any simulation started is a test failure (the refusals must come before compiling)."""
    import mowr_jax.engine

    def refuse(*args, **kwargs):
        raise AssertionError("a simulation was started")

    monkeypatch.setattr(mowr_jax.engine, "simulate_async", refuse)


# ------------------------------------------------------------------ 1. provenance
def _make_foreign(kind, out, runs):
    target = os.path.join(out, "parts", PARTS[0])
    if kind in ("other_seed", "other_study"):
        src = os.path.join(runs["seed4" if kind == "other_seed" else "other"], "parts", PARTS[0])
        shutil.copy(src, target)
        shutil.copy(src + ".sha256", target + ".sha256")
        return target, "belongs to another run: its " + ("seed is 4" if kind == "other_seed"
                                                        else "study_hash")
    if kind == "renamed":  # own chunk 1 under the name of chunk 0, with its checksum
        shutil.copy(os.path.join(out, "parts", PARTS[1]), target)
        rehash(target)
        return target, "its chunk is 1, this run's is 0"
    if kind == "no_provenance":  # the same rows, written by pandas: no provenance
        runs["table"].iloc[:2].to_parquet(target, index=False)
        rehash(target)
        return target, "carries no mowr_jax provenance"
    extra = os.path.join(out, "parts", "part-0007-00000.parquet")  # kind == "extra_part"
    shutil.copy(os.path.join(out, "parts", PARTS[0]), extra)
    return extra, "is not a part of this run"


@pytest.mark.parametrize("mode", ["resume", "join"])
@pytest.mark.parametrize("kind", ["other_seed", "other_study", "renamed", "no_provenance",
                                  "extra_part"])
def test_foreign_part_is_refused_naming_the_file(kind, mode, files, runs, tmp_path,
                                                 no_simulation):
    """A part of another run mixed into a run: --resume, and a process joining a multi-process
    run, refuse it naming the file; the directory is left as it was."""
    out = copy_run(runs["ref"], tmp_path / "out")
    path, needle = _make_foreign(kind, out, runs)
    before = snapshot(out)
    if mode == "resume":
        code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--resume", "--quiet"])
        line = one_error(err)
        assert code == 2
    else:
        with pytest.raises(ValueError) as info:
            run_study(load_study(files["tiny"]), out, chunk_size=2, quiet=True,
                      process_index=1, process_count=2)
        line = str(info.value)
    assert path in line and needle in line, line
    assert snapshot(out) == before


def test_fresh_run_never_adopts_parts(files, runs, tmp_path, no_simulation):
    """Parts copied into a directory without a manifest: a fresh run refuses, naming a part
    (nothing written); the issue's case, parts of seed 3 resumed as seed 1, is refused too."""
    out = copy_run(runs["ref"], tmp_path / "out", manifest=False)
    before = snapshot(out)
    code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--quiet"])
    line = one_error(err)
    assert code == 2 and "but no manifest.json" in line and PARTS[0] in line, line
    code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--quiet", "--seed", "1",
                        "--resume"])
    line = one_error(err)
    assert code == 2 and "its seed is 3, this run's is 1" in line and PARTS[0] in line, line
    assert snapshot(out) == before


def test_resume_adopts_verified_own_parts_without_manifest(files, runs, tmp_path):
    out = copy_run(runs["ref"], tmp_path / "out", manifest=False)
    code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--quiet", "--resume"])
    assert code == 0, err
    pd.testing.assert_frame_equal(read_table(out)[0], runs["table"])
    assert_no_stray(out)


# ------------------------------------------------------------------ 1. integrity
def _damage(kind, path):
    if kind == "flipped_byte":
        flip_in_data_page(path)
        return "fails its sha256 checksum"
    if kind == "flipped_byte_rehashed":  # the sha256 matches: the page CRC catches it
        flip_in_data_page(path)
        rehash(path)
        return "CRC checksum verification failed"
    if kind == "truncated":
        data = open(path, "rb").read()
        open(path, "wb").write(data[: len(data) // 2])
        return "is not a readable parquet file"
    if kind == "empty":
        open(path, "wb").close()
        return "is not a readable parquet file"
    os.remove(path + ".sha256")  # kind == "no_checksum"
    return "has no valid checksum file"


DAMAGE = ["flipped_byte", "flipped_byte_rehashed", "truncated", "empty", "no_checksum"]


@pytest.mark.parametrize("kind", DAMAGE)
def test_damaged_part_is_rerun_by_resume(kind, files, runs, tmp_path):
    """--resume names the damaged part, runs its chunk again and gives the reference table."""
    out = copy_run(runs["ref"], tmp_path / "out")
    path = os.path.join(out, "parts", PARTS[1])
    needle = _damage(kind, path)
    code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--resume"])
    assert code == 0, err
    warning = [line for line in err.splitlines() if path in line]
    assert warning and needle in warning[0] and "run again" in warning[0], err
    pd.testing.assert_frame_equal(read_table(out)[0], runs["table"])
    assert all(sidecar_ok(os.path.join(out, "parts", p)) for p in PARTS)
    assert_no_stray(out)


@pytest.mark.parametrize("kind", DAMAGE)
def test_damaged_part_refused_without_resume(kind, files, runs, tmp_path, no_simulation):
    """Without --resume (a process joining a run) a damaged part is refused, naming it."""
    out = copy_run(runs["ref"], tmp_path / "out")
    path = os.path.join(out, "parts", PARTS[1])
    needle = _damage(kind, path)
    before = snapshot(out)
    with pytest.raises(ValueError) as info:
        run_study(load_study(files["tiny"]), out, chunk_size=2, quiet=True, process_index=0,
                  process_count=2)
    assert path in str(info.value) and needle in str(info.value) and "--resume" in str(
        info.value)
    assert snapshot(out) == before


def test_consolidation_refuses_a_damaged_part_and_leaves_no_temporary_table(runs, files,
                                                                            tmp_path):
    """write_table verifies every part as it reads it: the issue's undecodable part gives an
    error naming the part, no table and no table.parquet.tmp-*."""
    from mowr_jax.studies.parts import provenance
    from mowr_jax.studies.table import write_table

    out = copy_run(runs["ref"], tmp_path / "out")
    path = os.path.join(out, "parts", PARTS[2])
    _damage("flipped_byte_rehashed", path)
    manifest = json.load(open(os.path.join(out, "manifest.json")))
    expected = {p: provenance(manifest, 0, k, 2 * k, 2) for k, p in enumerate(PARTS)}
    with pytest.raises(ValueError, match="CRC") as info:
        write_table(out, load_study(files["tiny"]), manifest, expected)
    assert path in str(info.value)
    assert not os.path.exists(os.path.join(out, "table.parquet"))
    assert_no_stray(out)


def test_corrupt_table_is_refused_by_summarize(runs, tmp_path):
    out = copy_run(runs["ref"], tmp_path / "out", table=True)
    table = os.path.join(out, "table.parquet")
    flip_in_data_page(table)
    code, stdout, err = cli(["summarize", out])
    line = one_error(err)
    assert code == 2 and stdout == "" and table in line and "CRC" in line, line


def test_stale_checksum_without_part_and_stale_temporaries_do_not_matter(files, runs,
                                                                         tmp_path):
    """A run killed between the two renames leaves a checksum without its part; a killed run
    leaves a temporary part: --resume runs the chunk and gives the reference table."""
    out = copy_run(runs["ref"], tmp_path / "out")
    path = os.path.join(out, "parts", PARTS[2])
    os.remove(path)
    with open(path + ".tmp-host-123", "wb") as f:
        f.write(b"half a part")
    code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--quiet", "--resume"])
    assert code == 0, err
    pd.testing.assert_frame_equal(read_table(out)[0], runs["table"])
    assert sidecar_ok(path)


# ------------------------------------------------------------------ 3. corrupt manifests
MANIFESTS = {"truncated": (None, "not valid JSON"), "empty": (b"", "empty"),
             "blank": (b" \n", "empty"), "list": (b"[1, 2]", "a JSON list, not an object"),
             "null": (b"null", "a JSON NoneType, not an object"),
             "string": (b'"x"', "a JSON str, not an object"),
             "no_seed": (None, "missing or invalid field 'seed'"),
             "binary": (b"\xff\xfe\x00", "not UTF-8 text"),
             "directory": (None, "cannot be read: Is a directory")}


@pytest.mark.parametrize("resume", [False, True])
@pytest.mark.parametrize("kind", list(MANIFESTS))
def test_corrupt_manifest_is_one_line_naming_it(kind, resume, files, runs, tmp_path,
                                                no_simulation):
    out = copy_run(runs["ref"], tmp_path / "out")
    path = os.path.join(out, "manifest.json")
    content, needle = MANIFESTS[kind]
    if kind == "truncated":
        content = open(path, "rb").read()[:40]
    elif kind == "no_seed":
        doc = json.load(open(path))
        del doc["seed"]
        content = json.dumps(doc).encode()
    if kind == "directory":
        os.remove(path)
        os.mkdir(path)
    else:
        open(path, "wb").write(content)
    before = snapshot(out)
    code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--quiet"]
                       + (["--resume"] if resume else []))
    line = one_error(err)
    assert code == 2 and path in line and needle in line, line
    assert snapshot(out) == before


# ------------------------------------------------------------------ 3. --out unwritable
def _unwritable(kind, tmp_path):
    """(--out, the words the message must hold) for each kind."""
    blocker = tmp_path / "a_file"
    blocker.write_text("keep me")
    if kind == "existing_file":
        return str(blocker), "is an existing file"
    if kind == "under_a_file":
        return str(blocker / "out"), "cannot be written (Not a directory)"
    if kind in ("proc", "sys"):
        return f"/{kind}/mowr-fault-test", "kernel pseudo file system"
    out = tmp_path / "out"  # kind == "parts_is_a_file"
    out.mkdir()
    (out / "parts").write_text("not a directory")
    return str(out), f"cannot be written (File exists {out / 'parts'})"


@pytest.mark.parametrize("kind", ["existing_file", "under_a_file", "proc", "sys",
                                  "parts_is_a_file"])
def test_unwritable_out_is_refused_before_compiling(kind, files, tmp_path, no_simulation):
    out, needle = _unwritable(kind, tmp_path)
    before = snapshot(tmp_path)
    code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--quiet"])
    line = one_error(err)
    assert code == 2 and f"--out {out!r}" in line and needle in line, line
    assert snapshot(tmp_path) == before and not os.path.isdir(os.path.join(out, "parts"))


@pytest.mark.parametrize("kind", ["read_only", "full"])
def test_read_only_or_full_file_system_is_refused(kind, files, tmp_path, no_simulation):
    options = "ro,size=256k" if kind == "read_only" else "size=64k"
    with tmpfs(tmp_path / "mnt", options) as mnt:
        if kind == "full":
            with contextlib.suppress(OSError), open(os.path.join(mnt, "filler"), "wb") as f:
                while True:
                    f.write(b"\0" * 4096)
                    f.flush()
        before = snapshot(mnt)
        out = os.path.join(mnt, "out")
        code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--quiet"])
        line = one_error(err)
        words = "read-only" if kind == "read_only" else "no space left"
        assert code == 2 and f"--out {out!r}" in line and words in line, line
        assert snapshot(mnt) == before and not os.path.exists(out)


def test_disk_full_mid_run_says_resume_continues(files, runs, tmp_path):
    """A tmpfs that takes one part: the run stops with a clear error naming --resume; with
    more space, --resume completes it to the reference table."""
    with tmpfs(tmp_path / "mnt", "size=48k") as mnt:
        out = os.path.join(mnt, "out")
        code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--quiet"])
        line = one_error(err)
        assert code == 2 and "no space left" in line and "--resume" in line, line
        assert os.path.join(out, "parts") in line
        assert_no_stray(out)
        done = [p for p in PARTS if os.path.exists(os.path.join(out, "parts", p))]
        assert done and all(sidecar_ok(os.path.join(out, "parts", p)) for p in done)
        subprocess.run(["mount", "-o", "remount,size=2m", mnt], check=True, timeout=30)
        code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--quiet", "--resume"])
        assert code == 0, err
        pd.testing.assert_frame_equal(read_table(out)[0], runs["table"])
        assert_no_stray(out)


# ------------------------------------------------------------------ 1./3. seeds
@pytest.mark.parametrize("seed", [2**64, 2**70, -1])
@pytest.mark.parametrize("command", ["run", "simulate"])
def test_out_of_range_seed_is_refused(seed, command, files, tmp_path, no_simulation):
    out = tmp_path / "out"
    argv = ["run", files["tiny"], "--out", out, *CHUNK] if command == "run" else \
        ["simulate", "--teams", "1", "--steps", "1"]
    code, stdout, err = cli([*argv, "--seed", seed])
    line = one_error(err)
    assert code == 2 and stdout == "", err
    assert line == f"mowr-jax {command}: error: --seed must be an integer in [0, 2^64 - 1], " \
                   f"got {seed}"
    assert not out.exists()


def test_out_of_range_study_seed_is_refused_by_run_study(files, tmp_path):
    study = load_study(files["tiny"])
    for seed in (2**64, -3):
        with pytest.raises(ValueError, match=r"seed must be an integer in \[0, 2\^64 - 1\]"):
            run_study(study.with_overrides(seed=seed), str(tmp_path / "out"), quiet=True)
    assert not (tmp_path / "out").exists()


def test_adjacent_and_2_32_apart_seeds_give_different_tables(files, runs, tmp_path):
    """Seeds 0, 1, 2^32, 2^32 + 1 and 2^64 - 1: five different streams (JAX's PRNGKey keeps 32
    bits: 2^32 used to give exactly the seed-0 table); each table records its seed."""
    seeds = [0, 1, 2**32, 2**32 + 1, 2**64 - 1]
    draws = {}
    for seed in seeds:
        out = tmp_path / f"s{seed}"
        code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--quiet", "--seed",
                            seed])
        assert code == 0, err
        table, meta = read_table(str(out))
        assert meta["seed"] == seed and (table.seed == seed).all()
        draws[seed] = table[["noise_scale", "x0_offset_rms", "iae"]].to_numpy()
    for i, a in enumerate(seeds):
        for b in seeds[i + 1:]:
            assert not np.any(draws[a] == draws[b]), (a, b)
    assert read_table(str(tmp_path / f"s{2**64 - 1}"))[0].seed.dtype == np.uint64


# ------------------------------------------------------------------ 3. gains files
GAINS = {
    "controller_not_a_name": ({"controller": 3, "gains": {"k1": 2.0}}, "'controller' must be"),
    "gain_a_string": ({"controller": "super_twisting", "gains": {"k1": "2", "k2": 1.0}},
                      "gains['k1'] must be a finite number, got '2'"),
    "gain_a_bool": ({"controller": "super_twisting", "gains": {"k1": True}},
                    "gains['k1'] must be a finite number, got True"),
    "gain_nan": ('{"controller": "super_twisting", "gains": {"k1": NaN}}',
                 "gains['k1'] must be a finite number, got nan"),
    "gains_empty": ({"controller": "super_twisting", "gains": {}}, "a non-empty object"),
    "gains_a_list": ({"controller": "super_twisting", "gains": [1, 2]},
                     "keys 'controller' and 'gains'"),
    "observer_a_list": ({"controller": "super_twisting", "gains": {"k1": 2.0},
                         "observer_gains": [1]}, "'observer_gains' must be"),
    "cell_a_string": ({"controller": "super_twisting", "gains": {"k1": 2.0},
                       "study_cell": "x"}, "'study_cell' must be an object"),
    "example_a_string": ({"controller": "super_twisting", "gains": {"k1": 2.0},
                          "study_cell": {"example": "2"}}, "study_cell 'example' must be 1 or 2"),
    "not_json": ('{"controller": "super_twisting", "gai', "cannot read a gains JSON"),
    "not_utf8": (b"\xff\xfe{", "cannot read a gains JSON"),
    "a_list": ([1, 2], "expected the tuned_gains.json"),
    "unknown_controller": ({"controller": "nope", "gains": {"k1": 2.0}},
                           "no cell with controller 'nope'"),
    "a_directory": (None, "cannot read a gains JSON (Is a directory)"),
}


@pytest.mark.parametrize("kind", list(GAINS))
def test_bad_gains_file_is_one_line_naming_it(kind, files, tmp_path, no_simulation):
    doc, needle = GAINS[kind]
    path = tmp_path / "tuned_gains.json"
    if doc is None:
        path.mkdir()
    elif isinstance(doc, bytes):
        path.write_bytes(doc)
    else:
        path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    out = tmp_path / "out"
    code, _, err = cli(["run", files["tiny"], "--out", out, *CHUNK, "--quiet", "--gains", path])
    line = one_error(err)
    assert code == 2 and "--gains" in line and needle in line, line
    if kind != "unknown_controller":
        assert str(path) in line
    assert not out.exists()


# ------------------------------------------------------------------ 3. summarize / plot
def _not_a_result(kind, runs, tmp_path):
    path = tmp_path / "table.parquet"
    if kind == "other_parquet":
        pd.DataFrame({"a": [1, 2], "b": ["x", "y"]}).to_parquet(path)
        return str(path), "is not a mowr_jax result table (no column 'run_index', 'status'"
    if kind == "wrong_types":
        frame = runs["table"].copy()
        frame["converged"] = frame["converged"].map(str)
        frame.to_parquet(path)
        return str(path), "column 'converged' holds string values, not bool values"
    if kind == "bad_metadata":
        import pyarrow as pa

        table = pa.Table.from_pandas(runs["table"], preserve_index=False)
        pq.write_table(table.replace_schema_metadata({b"mowr_jax": b"{broken"}), path)
        return str(path), "its mowr_jax metadata (key 'mowr_jax') is corrupt"
    if kind == "no_rows":
        runs["table"].iloc[:0].to_parquet(path)
        return str(path), "is a result table without rows"
    if kind == "text_file":
        path.write_text("run_index,status\n")
        return str(path), "is not a readable parquet table"
    if kind == "unfinished_run":
        out = copy_run(runs["ref"], tmp_path / "run")
        return out, "the run is unfinished"
    (tmp_path / "empty_dir").mkdir()  # kind == "empty_directory"
    return str(tmp_path / "empty_dir"), "no result table at"


@pytest.mark.parametrize("command", ["summarize", "plot"])
@pytest.mark.parametrize("kind", ["other_parquet", "wrong_types", "bad_metadata", "no_rows",
                                  "text_file", "unfinished_run", "empty_directory"])
def test_summarize_and_plot_refuse_what_is_not_a_result(kind, command, runs, tmp_path):
    path, needle = _not_a_result(kind, runs, tmp_path)
    before = snapshot(tmp_path)
    code, stdout, err = cli([command, path])
    line = one_error(err)
    assert code == 2 and stdout == "" and needle in line, line
    assert snapshot(tmp_path) == before  # no figures directory either


@pytest.mark.parametrize("kind", ["existing_file", "proc"])
def test_plot_out_that_cannot_be_written(kind, runs, tmp_path):
    out = str(tmp_path / "fig.png") if kind == "existing_file" else "/proc/mowr-figures"
    if kind == "existing_file":
        open(out, "w").write("not a directory")
    before = snapshot(tmp_path)
    code, stdout, err = cli(["plot", runs["ref"], "--out", out])
    line = one_error(err)
    needle = "is an existing file" if kind == "existing_file" else "kernel pseudo file system"
    assert code == 2 and stdout == "" and f"--out {out!r}" in line and needle in line, line
    assert snapshot(tmp_path) == before


# ------------------------------------------------------------------ 2. devices
@pytest.mark.parametrize("command", ["run", "simulate", "bench"])
def test_absurd_device_count_is_refused_by_the_parser(command, files):
    from mowr_jax.commands.arguments import max_devices

    argv = [command] + ([files["tiny"]] if command == "run" else [])
    code, stdout, err = cli([*argv, "--devices", 100000])
    line = one_error(err)
    assert code == 2 and stdout == "" and "argument --devices" in line, line
    assert f"1..{max_devices()}" in line and "got 100000" in line


def test_device_count_beyond_the_local_devices_is_refused_before_writing(files, tmp_path,
                                                                         no_simulation):
    import jax

    n = len(jax.local_devices())
    out = tmp_path / "out"
    code, _, err = cli(["run", files["tiny"], "--out", out, "--devices", n + 1, "--quiet"])
    line = one_error(err)
    assert code == 2 and f"between 1 and the {n} local devices, got {n + 1}" in line, line
    assert not out.exists()


@pytest.mark.parametrize("how", ["flag", "env"])
def test_absurd_device_count_does_not_hang_a_fresh_process(how):
    """The real entry point: refused before XLA starts (it used to hang in make_cpu_client)."""
    env = dict(os.environ)
    argv = [sys.executable, "-m", "mowr_jax.cli", "simulate", "--teams", "1", "--steps", "1"]
    if how == "flag":
        argv += ["--devices", "100000"]
    else:
        env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=100000"
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=120, env=env)
    line = one_error(proc.stderr)
    assert proc.returncode == 2 and proc.stdout == "", proc.stderr
    assert ("--devices" if how == "flag" else "XLA_FLAGS") in line and "100000" in line, line


# ------------------------------------------------------------------ 3. study files
def test_study_file_that_exits_is_one_line(tmp_path, no_simulation):
    bad = tmp_path / "exits.py"
    bad.write_text("import sys\nsys.exit(3)\n")
    code, _, err = cli(["run", bad, "--out", tmp_path / "out"])
    line = one_error(err)
    assert code == 2 and f"study file {str(bad)!r}, line 2: SystemExit: 3" in line, line
    assert not (tmp_path / "out").exists()
