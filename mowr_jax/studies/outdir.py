"""The output directory of a command and the manifest of a result directory.

Everything here runs before anything is compiled, and a check that fails leaves nothing behind:
the directories it created are removed again, its probe file too. Errors are ``ValueError`` in
one line naming the path (the command line prints them as they are).
"""

from __future__ import annotations

import errno
import json
import os
import socket

MANIFEST = "manifest.json"
MANIFEST_KEYS = {"study": str, "study_hash": str, "seed": int, "teams_per_cell": int,
                 "chunk_size": int, "versions": dict, "finished": list}
_PSEUDO = ("/proc", "/sys")


def temporary(path: str) -> str:
    """The temporary name under which this process writes `path` before renaming it: unique
    per host and process (processes on several hosts may share one directory)."""
    return f"{path}.tmp-{socket.gethostname()}-{os.getpid()}"


def _created_by_makedirs(path: str) -> list[str]:
    """The directories os.makedirs(path) would create, deepest first."""
    missing, p = [], os.path.abspath(path)
    while not os.path.exists(p):
        missing.append(p)
        parent = os.path.dirname(p)
        if parent == p:
            break
        p = parent
    return missing


def remove_created(dirs: list[str]) -> None:
    """Remove the (empty) directories a check created, deepest first."""
    for d in dirs:
        try:
            os.rmdir(d)
        except OSError:
            pass


def os_problem(err: OSError) -> str:
    """An OSError in words, the usual causes of a failed write named."""
    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        return "no space left on its file system"
    if err.errno == errno.EROFS:
        return "its file system is read-only"
    return err.strerror or str(err)


def check_output_dir(out_dir: str, flag: str = "--out", need_bytes: int = 0) -> list[str]:
    """Make sure `out_dir` is a directory this process can write (creating it if needed) with
    about `need_bytes` free; returns the directories created (see ``remove_created``).

    Refused, in one line: an existing file, a path under /proc or /sys, a directory that
    cannot be created or written (permissions, a read-only file system), no space left."""
    if not isinstance(out_dir, (str, os.PathLike)) or not os.fspath(out_dir).strip():
        raise ValueError(f"{flag} must be a directory path, got {out_dir!r}")
    out_dir = os.fspath(out_dir)
    path = os.path.abspath(out_dir)
    if path == os.path.dirname(path):
        raise ValueError(f"{flag} {out_dir!r} is the root of the file system; give a directory "
                         f"for the results")
    if any(path == p or path.startswith(p + os.sep) for p in _PSEUDO):
        raise ValueError(f"{flag} {out_dir!r} is on a kernel pseudo file system ({path.split(os.sep)[1]}"
                         f"); give a directory on a disk")
    if os.path.exists(path) and not os.path.isdir(path):
        raise ValueError(f"{flag} {out_dir!r} is an existing file, not a directory")
    created = _created_by_makedirs(path)
    probe = temporary(os.path.join(path, ".write-test"))
    try:
        os.makedirs(path, exist_ok=True)
        with open(probe, "wb") as f:
            f.write(b"\0" * 4096)
            f.flush()
            os.fsync(f.fileno())
        os.remove(probe)
        free = _free_bytes(path)
    except OSError as err:
        _remove_probe(probe)
        remove_created(created)
        raise ValueError(f"{flag} {out_dir!r} cannot be written ({os_problem(err)})") from None
    if free is not None and free < need_bytes:
        remove_created(created)
        raise ValueError(f"{flag} {out_dir!r}: {free / 1e6:.1f} MB free on its file system, the "
                         f"run needs about {need_bytes / 1e6:.1f} MB")
    return created


def _remove_probe(probe: str) -> None:
    try:
        os.remove(probe)
    except OSError:
        pass


def _free_bytes(path: str) -> int | None:
    try:
        st = os.statvfs(path)
    except (OSError, AttributeError):
        return None
    return st.f_bavail * st.f_frsize


def replace_atomically(path: str, write) -> str:
    """``write(tmp)`` to a temporary file beside ``path``, then rename it to ``path`` (the
    temporary is removed if anything fails, so ``path`` is never half-written). Returns path."""
    tmp = temporary(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        _remove_probe(tmp)
        raise
    return path


def atomic_write_text(path: str, text: str) -> str:
    """``text`` to ``path`` through :func:`replace_atomically`."""
    def write(tmp):
        with open(tmp, "w") as f:
            f.write(text)

    return replace_atomically(path, write)


def atomic_write_json(path: str, data: dict) -> None:
    """Write `data` to `path` through a fsynced temporary file and a rename (nothing is left
    behind on failure)."""
    tmp = temporary(path)
    try:
        with open(tmp, "w") as f:
            json.dump(data, f, indent=1, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        _remove_probe(tmp)
        raise


def load_manifest(out_dir: str) -> dict | None:
    """The manifest of a result directory, None if it has none; a ValueError naming the file
    if it is empty, truncated, not a JSON object or lacks a field."""
    path = os.path.join(out_dir, MANIFEST)
    if not os.path.exists(path):
        return None
    data, problem = _parse_manifest(path)
    if problem:
        raise ValueError(f"{path} is not a valid manifest ({problem}); move it away and rerun "
                         f"with --resume to continue from the verified parts, or use a new --out")
    return data


def _parse_manifest(path: str) -> tuple[dict | None, str | None]:
    """(the manifest, None) or (None, what is wrong with the file at `path`)."""
    try:
        with open(path, "rb") as f:
            text = f.read().decode()
    except OSError as err:
        return None, f"cannot be read: {err.strerror}"
    except UnicodeDecodeError:
        return None, "not UTF-8 text"
    if not text.strip():
        return None, "empty"
    try:
        data = json.loads(text)
    except ValueError:
        return None, "not valid JSON, truncated?"
    if not isinstance(data, dict):
        return None, f"a JSON {type(data).__name__}, not an object"
    bad = [k for k, t in MANIFEST_KEYS.items()
           if isinstance(data.get(k), bool) or not isinstance(data.get(k), t)]
    return (None, f"missing or invalid field {bad[0]!r}") if bad else (data, None)
