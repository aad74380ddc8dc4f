"""JAX's persistent compilation cache, as the command line uses it.

XLA compiles each static configuration (model, controller, observer, team size, chunk size,
metrics) into one program: 2.5-3 s for the bench workload, 10-15 s for a larger team. A
second call of the same configuration need not pay it again: JAX can keep compiled programs
on disk, keyed by the program's HLO, the XLA flags, the backend and the jax/jaxlib versions
(so a cached program is the very program a fresh compile gives: results are bit-identical, and
an upgrade or another flag set simply misses).

The command line turns the cache on (``enable``, called once by ``mowr_jax.cli`` before the
command runs) in the user's cache directory; library code never does (no import-time side
effects). It is off with ``--no-compile-cache`` or ``MOWR_JAX_COMPILE_CACHE=off``;
``MOWR_JAX_COMPILE_CACHE=/some/dir`` moves it. A cache directory that cannot be created or
written turns it off with a warning (a cache is never a reason to fail a run).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ENV = "MOWR_JAX_COMPILE_CACHE"
"""Environment variable: ``off`` (also ``0``, ``false``, ``no``, ``none``) or a directory."""
_OFF = {"off", "0", "false", "no", "none"}

MIN_COMPILE_SECONDS = 0.0
"""Programs cached from this compile time on. JAX's default (1 s) would skip the many small
programs of a study (key derivation, table columns, checks) that together cost seconds."""


def default_directory() -> Path:
    """``$XDG_CACHE_HOME/mowr_jax/xla``, else ``~/.cache/mowr_jax/xla``."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mowr_jax" / "xla"


def requested_directory(disabled_by_flag: bool = False) -> Path | None:
    """The cache directory the user asked for, or None when it is off (flag or environment)."""
    if disabled_by_flag:
        return None
    value = os.environ.get(ENV, "").strip()
    if value.lower() in _OFF:
        return None
    return Path(value).expanduser() if value else default_directory()


_SETTINGS = {"jax_compilation_cache_dir": None,
             "jax_persistent_cache_min_compile_time_secs": MIN_COMPILE_SECONDS,
             "jax_persistent_cache_min_entry_size_bytes": 0}
"""JAX's options for the cache. No size bound: JAX's eviction needs the ``filelock`` package,
which mowr_jax does not depend on. A program is 10 kB-1 MB; deleting the directory is always
safe (the next call compiles again)."""


def enable(directory: Path | None) -> Path | None:
    """Point JAX's persistent cache at ``directory`` (None: leave it off). Returns the directory
    in use, or None if it is off or could not be used (a one-line warning on stderr then).

    Before jax is imported this sets JAX's own environment variables (so a command that never
    imports jax, ``plan`` or ``summarize``, does not pay for importing it, and processes the
    command starts inherit the cache); after, it updates ``jax.config``. A cache the user or the
    embedding program already configured (``JAX_COMPILATION_CACHE_DIR`` or
    ``jax_compilation_cache_dir``) is kept as it is."""
    configured = _configured()
    if configured:
        return Path(configured)
    if directory is None:
        return None
    try:
        directory.mkdir(parents=True, exist_ok=True)
        if not os.access(directory, os.W_OK | os.X_OK):
            raise PermissionError(f"{directory}: not writable")
    except OSError as err:
        print(f"mowr-jax: warning: compilation cache off ({err}); set {ENV} to a writable "
              f"directory or to 'off'", file=sys.stderr)
        return None
    settings = {**_SETTINGS, "jax_compilation_cache_dir": str(directory)}
    if "jax" in sys.modules:
        import jax

        for name, value in settings.items():
            jax.config.update(name, value)
    else:
        for name, value in settings.items():
            os.environ.setdefault(name.upper(), str(value))
    return directory


def _configured() -> str | None:
    if "jax" in sys.modules:
        import jax

        return jax.config.jax_compilation_cache_dir or None
    return os.environ.get("JAX_COMPILATION_CACHE_DIR") or None


def describe() -> dict:
    """The cache in use: {"dir": str | None, "entries": int, "megabytes": float}."""
    configured = _configured()
    if not configured or not os.path.isdir(configured):
        return {"dir": None, "entries": 0, "megabytes": 0.0}
    files = [e for e in os.scandir(configured) if e.is_file() and e.name.endswith("-cache")]
    size = sum(e.stat().st_size for e in files)
    return {"dir": configured, "entries": len(files), "megabytes": round(size / 2**20, 1)}
