"""Compiling, caching and loading the native time-loop kernels (engine/native_codegen.py).

Each kernel is C++ source compiled by the system's C++ compiler (``$CXX``, else ``c++``/``g++``)
into a shared library, loaded with ctypes and registered under a 63-bit id taken from the hash
of its source and compiler flags. One XLA FFI handler (``mowr_native_loop``, its source below,
compiled once per jaxlib and machine) runs every kernel: it looks up the ``kernel`` attribute
of the call in the table of registered kernels and calls it on the buffers. So a compiled XLA
program holds a kernel's id, never a pointer: a program from JAX's persistent cache, loaded in a
new process, finds its kernel again because tracing the program (which precedes the cache
lookup) builds and registers it; an id that is not registered is an error of the call, not a
crash.

Where: ``MOWR_JAX_NATIVE_CACHE`` (a directory, or ``off`` for a per-process temporary one), else
``native/`` inside JAX's compilation cache directory when one is set (the command line sets one
in ``~/.cache/mowr_jax``), else a per-process temporary directory. Libraries are written to a
temporary name and renamed, so concurrent processes never load a partial file. A library's name
is its hash, which covers the source, the flags, the compiler's version line and the machine
(``-march=native`` code must not travel to another CPU).
"""

from __future__ import annotations

import atexit
import ctypes
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path

ENV = "MOWR_JAX_NATIVE_CACHE"
FLAGS_ENV = "MOWR_JAX_NATIVE_CXXFLAGS"
"""Extra compiler flags, appended to CXX_FLAGS (part of the cache key)."""
CXX_FLAGS = ("-O2", "-std=c++17", "-march=native", "-mprefer-vector-width=512", "-ffp-contract=fast",
             "-fno-math-errno",
             "-fwrapv", "-fPIC", "-shared")
"""No fast-math: IEEE operations, NaN and inf included. Multiplies and adds may contract into FMAs
(``-ffp-contract=fast``), as XLA CPU contracts them: one rounding instead of two (measured: the
bench workload 1.11x faster); ``-mprefer-vector-width=512`` keeps GCC's own loops on 512-bit
vectors where the CPU has them (1.09x).
-fno-math-errno lets std::sqrt become the vector square-root instruction (errno is never read);
-fwrapv makes signed integer overflow wrap, as it does in XLA."""

HANDLER_SOURCE = r"""
#include <cstdint>
#include <mutex>
#include <thread>
#include <unordered_map>
#include <vector>
#include "xla/ffi/api/ffi.h"
namespace ffi = xla::ffi;
/* kernel(batch, first, last, n_steps, every, ins, outs): the teams first .. last - 1 */
typedef void (*kernel_fn)(int64_t, int64_t, int64_t, int64_t, int64_t, const void* const*,
                          void* const*);
static std::mutex table_mutex;
static std::unordered_map<int64_t, kernel_fn> table;
extern "C" void mowr_register(int64_t id, void* fn) {
  std::lock_guard<std::mutex> lock(table_mutex);
  table[id] = (kernel_fn)fn;
}
static ffi::Error run(ffi::RemainingArgs args, ffi::RemainingRets rets, int64_t kernel,
                      int64_t batch, int64_t n_steps, int64_t every, int64_t lanes,
                      int64_t threads) {
  kernel_fn fn = nullptr;
  {
    std::lock_guard<std::mutex> lock(table_mutex);
    auto it = table.find(kernel);
    if (it != table.end()) fn = it->second;
  }
  if (fn == nullptr)
    return ffi::Error(ffi::ErrorCode::kNotFound, "mowr_jax native loop: kernel not registered");
  std::vector<const void*> ins(args.size());
  std::vector<void*> outs(rets.size());
  /* (batch,), (n, batch) or shared (n,) inputs; outputs (batch,), (n, batch), (rows, batch),
     (rows, n, batch): the kernel knows which is which (its generator wrote the offsets) */
  for (size_t i = 0; i < args.size(); ++i) {
    auto b = args.get<ffi::AnyBuffer>(i);
    if (!b.has_value()) return b.error();
    ins[i] = b->untyped_data();
    if (b->element_count() == 0)
      return ffi::Error(ffi::ErrorCode::kInvalidArgument, "mowr_jax native loop: an empty input");
  }
  for (size_t i = 0; i < rets.size(); ++i) {
    auto r = rets.get<ffi::AnyBuffer>(i);
    if (!r.has_value()) return r.error();
    outs[i] = (*r)->untyped_data();
    if ((int64_t)(*r)->element_count() % batch != 0)
      return ffi::Error(ffi::ErrorCode::kInvalidArgument,
                        "mowr_jax native loop: an output is not in whole batches");
  }
  if (lanes <= 0 || batch % lanes != 0)
    return ffi::Error(ffi::ErrorCode::kInvalidArgument, "mowr_jax native loop: batch not in whole blocks");
  /* whole blocks split over the threads; each team's lanes are computed alike in any split */
  int64_t blocks = batch / lanes, parts = threads < 1 ? 1 : (threads > blocks ? blocks : threads);
  std::vector<std::thread> pool;
  for (int64_t t = 1; t < parts; ++t)
    pool.emplace_back(fn, batch, blocks * t / parts * lanes, blocks * (t + 1) / parts * lanes,
                      n_steps, every, ins.data(), outs.data());
  if (parts > 0) fn(batch, 0, blocks / parts * lanes, n_steps, every, ins.data(), outs.data());
  for (auto& th : pool) th.join();
  return ffi::Error::Success();
}
XLA_FFI_DEFINE_HANDLER_SYMBOL(mowr_native_loop, run, ffi::Ffi::Bind()
    .RemainingArgs().RemainingRets().Attr<int64_t>("kernel").Attr<int64_t>("batch")
    .Attr<int64_t>("n_steps")
    .Attr<int64_t>("every").Attr<int64_t>("lanes").Attr<int64_t>("threads"));
"""

TARGET = "mowr_native_loop"
"""The FFI target name of the handler."""

last_build: dict = {}
"""The kernel library loaded last: {"path", "compiled" (False: found in the cache), "seconds",
"handler_seconds" (loading, or compiling, the FFI handler first, once per process)}."""
_lock = threading.Lock()
_loaded: dict = {}  # kernel id -> ctypes library (kept alive)
_handler = None


def compiler() -> str | None:
    """The C++ compiler to use (``$CXX``, else c++ or g++ on the PATH), or None."""
    env = os.environ.get("CXX")
    if env:
        return shutil.which(env)
    return shutil.which("c++") or shutil.which("g++")


def compiler_version() -> str | None:
    """The first line of the compiler's ``--version`` (None without a compiler)."""
    cxx = compiler()
    return None if cxx is None else _compiler_id(cxx)


@functools.cache
def _compiler_id(cxx: str) -> str:
    version = subprocess.run([cxx, "--version"], capture_output=True, text=True, check=False)
    return (version.stdout.splitlines() or [""])[0]


@functools.cache
def _machine_id() -> str:
    model = ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("model name", "flags")):
                    model += line
    except OSError:
        pass
    return platform.machine() + platform.processor() + model


_tmp_dir = None


def cache_directory() -> Path:
    """Where kernels are compiled (see the module docstring)."""
    global _tmp_dir
    value = os.environ.get(ENV, "").strip()
    if value and value.lower() != "off":
        return Path(value).expanduser()
    if not value:
        import jax

        xla_dir = jax.config.jax_compilation_cache_dir
        if xla_dir:
            return Path(xla_dir) / "native"
    if _tmp_dir is None:
        _tmp_dir = tempfile.mkdtemp(prefix="mowr_jax_native_")
        atexit.register(shutil.rmtree, _tmp_dir, True)
    return Path(_tmp_dir)


def _flags(extra_flags: tuple = ()) -> tuple:
    return CXX_FLAGS + tuple(os.environ.get(FLAGS_ENV, "").split()) + tuple(extra_flags)


def _key(source: str, cxx: str, extra_flags: tuple = ()) -> str:
    return hashlib.sha256("\n".join([source, " ".join(_flags(extra_flags)), _compiler_id(cxx),
                                     _machine_id()]).encode()).hexdigest()


def _build(source: str, extra_flags: tuple = ()) -> tuple[Path, str, bool]:
    """Compile ``source`` into a shared library (or reuse the cached one): (path, hash,
    whether it was compiled now)."""
    cxx = compiler()
    if cxx is None:
        raise RuntimeError("no C++ compiler found (set CXX, or install g++)")
    flags = _flags(extra_flags)
    key = _key(source, cxx, extra_flags)
    directory = cache_directory()
    directory.mkdir(parents=True, exist_ok=True)
    lib = directory / f"{key[:32]}.so"
    compiled = not lib.exists()
    if compiled:
        fd, src = tempfile.mkstemp(suffix=".cc", dir=directory)
        with os.fdopen(fd, "w") as f:
            f.write(source)
        partial = f"{src}.so"
        try:
            done = subprocess.run([cxx, *flags, src, "-o", partial], capture_output=True,
                                  text=True, check=False)
            if done.returncode != 0:
                raise RuntimeError(f"the C++ compiler failed ({cxx}): "
                                   f"{done.stderr.strip()[-2000:]}")
            os.replace(partial, lib)
        finally:
            for path in (src, partial):
                if os.path.exists(path):
                    os.remove(path)
    return lib, key, compiled


def _ensure_handler():
    global _handler
    if _handler is not None:
        return _handler
    import jax
    import jax.ffi

    include = Path(jax.ffi.include_dir())
    # the headers' hash joins the cache key: a jaxlib upgrade in place rebuilds the handler
    headers = hashlib.sha256(b"".join(p.read_bytes() for p in
                                      sorted((include / "xla" / "ffi" / "api").glob("*.h"))))
    path, _, _ = _build(HANDLER_SOURCE, (f"-I{include}",
                                      f"-DMOWR_FFI_HEADERS={headers.hexdigest()[:16]}"))
    lib = ctypes.CDLL(str(path))
    jax.ffi.register_ffi_target(TARGET, jax.ffi.pycapsule(lib.mowr_native_loop), platform="cpu")
    lib.mowr_register.argtypes = [ctypes.c_int64, ctypes.c_void_p]
    _handler = lib
    return lib


def load_kernel(source: str, symbol: str) -> int:
    """Compile (or reuse) and register the kernel ``symbol`` of ``source``; returns its id for
    the FFI call's ``kernel`` attribute."""
    with _lock:
        t0 = time.perf_counter()
        fresh_handler = _handler is None
        handler = _ensure_handler()
        handler_s = time.perf_counter() - t0 if fresh_handler else 0.0
        t0 = time.perf_counter()
        path, key, compiled = _build(source)
        last_build.update(path=str(path), compiled=compiled,
                          seconds=round(time.perf_counter() - t0, 3),
                          handler_seconds=round(handler_s, 3))
        kernel_id = int(key[:15], 16)  # 60 bits: a positive int64
        if kernel_id not in _loaded:
            lib = ctypes.CDLL(str(path))
            handler.mowr_register(kernel_id, ctypes.cast(getattr(lib, symbol), ctypes.c_void_p))
            _loaded[kernel_id] = lib
        return kernel_id
