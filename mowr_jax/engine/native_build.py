"""Compiling, caching and loading the native time-loop kernels (engine/native_codegen.py).

Each kernel is C++ source compiled by the system's C++ compiler (``$CXX``, else ``c++``/``g++``)
into a shared library, loaded with ctypes and registered under a 63-bit id taken from the hash
of its source and compiler flags. One XLA FFI handler (``mowr_native_loop``, its source below,
compiled once per jaxlib and machine) runs every kernel: it looks up the ``kernel`` attribute
of the call in the table of registered kernels and calls it on the buffers. So a compiled XLA
program holds a kernel's id, never a pointer: a program from JAX's persistent cache, loaded in a
new process, finds its kernel again because tracing the program (which precedes the cache
lookup) builds and registers it; an id that is not registered is an error of the call, not a
crash. A kernel can be compiled in the background (``load_kernel(background=True)``, what the
engine does): its id is registered as pending at once, and a call waits in the handler until
the library is registered, or fails with the compiler's message.

Where: ``MOWR_JAX_NATIVE_CACHE`` (a directory, or ``off`` for a per-process temporary one), else
``native/`` inside JAX's compilation cache directory when one is set (the command line sets one
in ``~/.cache/mowr_jax``), else a per-process temporary directory (removed at exit; one left
by a killed process is removed by the next process that makes one). Libraries are written to a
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

FAST_COMPILE_FLAGS = ("-fno-schedule-insns2", "-fira-region=one")
"""GCC's options, added where the compiler takes them, that cut the kernels' compile time and
leave their results alone: no second instruction scheduling (an out-of-order core reorders
anyway) and one register-allocation region for the whole function. Neither pass can change an
arithmetic result (they move and assign registers after every operation is chosen), and the
outputs are bit-identical (tested). Measured on the AMD EPYC 2-core machine (2026-12-21): the
bench kernel's C++ 2.2-2.8 s -> 1.6-2.0 s, the 100-follower per-team kernel 2.6-3.1 s -> 1.9-2.3 s;
run times alternated in one process: 0.96x (bench) and 0.92x (100 followers) of before."""

HANDLER_SOURCE = r"""
#include <pthread.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include "xla/ffi/api/c_api.h"
/* kernel(batch, first, last, n_steps, every, ins, outs): the teams first .. last - 1 */
typedef void (*kernel_fn)(int64_t, int64_t, int64_t, int64_t, int64_t, const void* const*,
                          void* const*);
static pthread_mutex_t table_mutex = PTHREAD_MUTEX_INITIALIZER;
static pthread_cond_t table_changed = PTHREAD_COND_INITIALIZER;
/* a kernel id's entry: its function once registered; pending while its library is compiled
   in the background (a call waits for it), failed with the compiler's message */
enum { READY = 0, PENDING = 1, FAILED = 2 };
static int64_t* table_ids = 0;
static kernel_fn* table_fns = 0;
static int* table_state = 0;
static char** table_errors = 0;
static int64_t table_size = 0, table_cap = 0;
static int64_t entry(int64_t id) {  /* the entry of id, added if new; table_mutex held */
  int64_t i = 0;
  while (i < table_size && table_ids[i] != id) ++i;
  if (i == table_size) {
    if (table_size == table_cap) {
      table_cap = table_cap ? 2 * table_cap : 64;
      table_ids = (int64_t*)realloc(table_ids, table_cap * sizeof(int64_t));
      table_fns = (kernel_fn*)realloc(table_fns, table_cap * sizeof(kernel_fn));
      table_state = (int*)realloc(table_state, table_cap * sizeof(int));
      table_errors = (char**)realloc(table_errors, table_cap * sizeof(char*));
    }
    table_ids[i] = id; table_fns[i] = 0; table_state[i] = PENDING; table_errors[i] = 0;
    ++table_size;
  }
  return i;
}
extern "C" void mowr_register(int64_t id, void* fn) {
  pthread_mutex_lock(&table_mutex);
  int64_t i = entry(id);
  table_fns[i] = (kernel_fn)fn;
  table_state[i] = READY;
  pthread_cond_broadcast(&table_changed);
  pthread_mutex_unlock(&table_mutex);
}
extern "C" void mowr_pending(int64_t id) {
  pthread_mutex_lock(&table_mutex);
  int64_t i = entry(id);
  if (table_state[i] != READY) table_state[i] = PENDING;
  pthread_mutex_unlock(&table_mutex);
}
extern "C" void mowr_failed(int64_t id, const char* message) {
  pthread_mutex_lock(&table_mutex);
  int64_t i = entry(id);
  if (table_errors[i] == 0) table_errors[i] = strdup(message);  /* never freed: a call may hold it */
  table_state[i] = FAILED;
  pthread_cond_broadcast(&table_changed);
  pthread_mutex_unlock(&table_mutex);
}
/* the kernel of id, waiting while it is pending; 0 and *error set if it is not registered */
static kernel_fn lookup(int64_t id, const char** error) {
  kernel_fn fn = 0;
  *error = "mowr_jax native loop: kernel not registered";
  pthread_mutex_lock(&table_mutex);
  int64_t i = 0;
  while (i < table_size && table_ids[i] != id) ++i;
  if (i < table_size) {
    while (table_state[i] == PENDING) pthread_cond_wait(&table_changed, &table_mutex);
    if (table_state[i] == READY) fn = table_fns[i];
    else *error = table_errors[i];
  }
  pthread_mutex_unlock(&table_mutex);
  return fn;
}
static XLA_FFI_Error* fail(const XLA_FFI_Api* api, XLA_FFI_Error_Code code, const char* msg) {
  XLA_FFI_Error_Create_Args args;
  memset(&args, 0, sizeof(args));
  args.struct_size = XLA_FFI_Error_Create_Args_STRUCT_SIZE;
  args.message = msg;
  args.errc = code;
  return api->XLA_FFI_Error_Create(&args);
}
static int64_t elements(const XLA_FFI_Buffer* b) {
  int64_t n = 1;
  for (int64_t d = 0; d < b->rank; ++d) n *= b->dims[d];
  return n;
}
struct Part {  /* one thread's share of a call: teams first .. last - 1 */
  kernel_fn fn;
  int64_t batch, first, last, n_steps, every;
  const void* const* ins;
  void* const* outs;
};
static void* run_part(void* p) {
  Part* a = (Part*)p;
  a->fn(a->batch, a->first, a->last, a->n_steps, a->every, a->ins, a->outs);
  return 0;
}
static const char* NAMES[] = {"batch", "every", "kernel", "lanes", "n_steps", "threads"};
enum { N_ATTRS = 6 };
extern "C" XLA_FFI_Error* mowr_native_loop(XLA_FFI_CallFrame* frame) {
  const XLA_FFI_Api* api = frame->api;
  /* XLA's metadata query: the API version of the headers (what ffi.h's binding answers) */
  if (frame->extension_start != 0 &&
      frame->extension_start->type == XLA_FFI_Extension_Metadata) {
    XLA_FFI_Metadata_Extension* ext = (XLA_FFI_Metadata_Extension*)frame->extension_start;
    ext->metadata->api_version.struct_size = XLA_FFI_Api_Version_STRUCT_SIZE;
    ext->metadata->api_version.extension_start = 0;
    ext->metadata->api_version.major_version = XLA_FFI_API_MAJOR;
    ext->metadata->api_version.minor_version = XLA_FFI_API_MINOR;
    ext->metadata->traits = 0;
    return 0;
  }
  if (frame->stage != XLA_FFI_ExecutionStage_EXECUTE) return 0;
  int64_t v[N_ATTRS];
  if (frame->attrs.size != N_ATTRS)
    return fail(api, XLA_FFI_Error_Code_INVALID_ARGUMENT,
                "mowr_jax native loop: wrong attributes");
  for (int i = 0; i < N_ATTRS; ++i) {  /* sorted by name */
    const XLA_FFI_ByteSpan* name = frame->attrs.names[i];
    XLA_FFI_Scalar* s = (XLA_FFI_Scalar*)frame->attrs.attrs[i];
    if (frame->attrs.types[i] != XLA_FFI_AttrType_SCALAR || s->dtype != XLA_FFI_DataType_S64 ||
        name->len != strlen(NAMES[i]) || memcmp(name->ptr, NAMES[i], name->len) != 0)
      return fail(api, XLA_FFI_Error_Code_INVALID_ARGUMENT,
                  "mowr_jax native loop: wrong attributes");
    v[i] = *(int64_t*)s->value;
  }
  int64_t batch = v[0], every = v[1], kernel = v[2], lanes = v[3], n_steps = v[4], threads = v[5];
  const char* missing = 0;
  kernel_fn fn = lookup(kernel, &missing);
  if (fn == 0) return fail(api, XLA_FFI_Error_Code_NOT_FOUND, missing);
  int64_t n_in = frame->args.size, n_out = frame->rets.size;
  const void** ins = (const void**)malloc((n_in + 1) * sizeof(void*));
  void** outs = (void**)malloc((n_out + 1) * sizeof(void*));
  const char* bad = 0;
  /* (batch,), (n, batch) or shared (n,) inputs; outputs (batch,), (n, batch), (rows, batch),
     (rows, n, batch): the kernel knows which is which (its generator wrote the offsets) */
  for (int64_t i = 0; i < n_in; ++i) {
    XLA_FFI_Buffer* b = (XLA_FFI_Buffer*)frame->args.args[i];
    ins[i] = b->data;
    if (frame->args.types[i] != XLA_FFI_ArgType_BUFFER || elements(b) == 0)
      bad = "mowr_jax native loop: an empty input";
  }
  for (int64_t i = 0; i < n_out; ++i) {
    XLA_FFI_Buffer* b = (XLA_FFI_Buffer*)frame->rets.rets[i];
    outs[i] = b->data;
    if (frame->rets.types[i] != XLA_FFI_RetType_BUFFER || batch <= 0 || elements(b) % batch != 0)
      bad = "mowr_jax native loop: an output is not in whole batches";
  }
  if (!bad && (lanes <= 0 || batch % lanes != 0))
    bad = "mowr_jax native loop: batch not in whole blocks";
  if (bad) { free(ins); free(outs); return fail(api, XLA_FFI_Error_Code_INVALID_ARGUMENT, bad); }
  /* whole blocks split over the threads; each team's lanes are computed alike in any split */
  int64_t blocks = batch / lanes, parts = threads < 1 ? 1 : (threads > blocks ? blocks : threads);
  if (parts < 1) parts = 1;
  Part* work = (Part*)malloc(parts * sizeof(Part));
  pthread_t* pool = (pthread_t*)malloc(parts * sizeof(pthread_t));
  int* started = (int*)calloc(parts, sizeof(int));
  for (int64_t t = 0; t < parts; ++t) {
    Part p = {fn, batch, blocks * t / parts * lanes, blocks * (t + 1) / parts * lanes, n_steps,
              every, ins, outs};
    work[t] = p;
  }
  for (int64_t t = 1; t < parts; ++t)
    started[t] = pthread_create(&pool[t], 0, run_part, &work[t]) == 0;
  run_part(&work[0]);
  for (int64_t t = 1; t < parts; ++t) {  /* a thread that could not start: its share here */
    if (started[t]) pthread_join(pool[t], 0);
    else run_part(&work[t]);
  }
  free(work); free(pool); free(started); free(ins); free(outs);
  return 0;
}
"""
"""The FFI handler, on XLA's C API alone (xla/ffi/api/c_api.h): the C++ binding (ffi.h) costs
its compiler 2.0-2.2 s of header parsing, this 0.1 s (2026-12-15, g++ 12). It answers XLA's
metadata query with the headers' API version, as the binding does, reads the six int64
attributes by their sorted names, and checks the buffers as before."""

TARGET = "mowr_native_loop"
"""The FFI target name of the handler."""

last_build: dict = {}
"""The kernel library loaded last: {"path", "compiled" (False: found in the cache), "seconds",
"handler_seconds" (loading, or compiling, the FFI handler first, once per process),
"background" (compiled by load_kernel(background=True): updated when it is done, see
:func:`wait`)}."""
_lock = threading.Lock()
_loaded: dict = {}  # kernel id -> ctypes library (kept alive)
_pending: dict = {}  # kernel id -> the thread compiling it (load_kernel(background=True))
_failed: dict = {}  # kernel id -> why its background compile failed
_waits_at_exit = False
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


VECTOR_MACROS = (("__AVX512F__", 64), ("__AVX__", 32), ("__SSE2__", 16), ("__ARM_NEON", 16))
"""The compiler's predefined macros that give its widest vector register (bytes), widest first."""


def vector_bytes() -> int:
    """Width in bytes of the widest vector register the kernels' flags target (64 with AVX-512,
    32 with AVX/AVX2, 16 with SSE2 or NEON; 16 without a compiler). A kernel's block is one such
    register per value: a generic GCC vector wider than the target's registers is split by GCC
    into several, and costs it 10-50x the compile time (measured on an AVX2 machine: an
    elements kernel of 418 KB of C++, built with 512-bit vectors, was still compiling after
    15 min)."""
    cxx = compiler()
    return 16 if cxx is None else _vector_bytes(cxx, _flags())


@functools.cache
def _vector_bytes(cxx: str, flags: tuple) -> int:
    done = subprocess.run([cxx, *flags, "-dM", "-E", "-x", "c++", os.devnull], capture_output=True,
                          text=True, check=False)
    defined = {line.split()[1] for line in done.stdout.splitlines() if line.startswith("#define ")}
    return next((width for macro, width in VECTOR_MACROS if macro in defined), 16)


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
        _remove_stale_temporary_directories()
        _tmp_dir = tempfile.mkdtemp(prefix=f"{TMP_PREFIX}{os.getpid()}_")
        atexit.register(shutil.rmtree, _tmp_dir, True)
    return Path(_tmp_dir)


TMP_PREFIX = "mowr_jax_native_"
"""A per-process directory is ``<tmp>/mowr_jax_native_<pid>_<random>``."""


STALE_AFTER_S = 600.0
"""A dead process's directory is removed once it has not changed for this long (s)."""


def _remove_stale_temporary_directories() -> None:
    """Remove the per-process directories of processes that no longer run. Their own atexit
    removes them, but a process killed (SIGKILL, ``os._exit``, a crash) leaves its kernels
    behind, some MB each. A directory whose process is alive, whose name carries no process
    id, or that changed in the last STALE_AFTER_S is left alone: a reused pid only keeps a
    stale directory a while longer, and a process of another PID namespace that shares this
    temporary directory (where its pid looks dead) keeps a directory it compiles into."""
    root = Path(tempfile.gettempdir())
    for path in root.glob(f"{TMP_PREFIX}*_*"):
        pid = path.name[len(TMP_PREFIX):].split("_", 1)[0]
        if not pid.isdigit() or int(pid) == os.getpid() or _process_alive(int(pid)):
            continue
        try:
            if time.time() - path.stat().st_mtime < STALE_AFTER_S:
                continue
        except OSError:  # removed meanwhile
            continue
        shutil.rmtree(path, ignore_errors=True)


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):  # another user's process, or not a pid at all
        return True
    return True


def _flags(extra_flags: tuple = ()) -> tuple:
    cxx = compiler()
    fast = FAST_COMPILE_FLAGS if cxx is not None and _accepts(cxx, FAST_COMPILE_FLAGS) else ()
    return CXX_FLAGS + fast + tuple(os.environ.get(FLAGS_ENV, "").split()) + tuple(extra_flags)


@functools.cache
def _accepts(cxx: str, flags: tuple) -> bool:
    """Whether the compiler takes ``flags`` without an error or a warning."""
    done = subprocess.run([cxx, *flags, "-E", "-x", "c++", os.devnull], capture_output=True,
                          text=True, check=False)
    return done.returncode == 0 and not done.stderr.strip()


def _key(source: str, cxx: str, extra_flags: tuple = ()) -> str:
    return hashlib.sha256("\n".join([source, " ".join(_flags(extra_flags)), _compiler_id(cxx),
                                     _machine_id()]).encode()).hexdigest()


def _locate(source: str, extra_flags: tuple = ()) -> tuple[Path, str, list]:
    """(library path in the cache, hash, compiler command without the source and output) of
    ``source``; the cache directory is created."""
    cxx = compiler()
    if cxx is None:
        raise RuntimeError("no C++ compiler found (set CXX, or install g++)")
    key = _key(source, cxx, extra_flags)
    directory = cache_directory()
    directory.mkdir(parents=True, exist_ok=True)
    return directory / f"{key[:32]}.so", key, [cxx, *_flags(extra_flags)]


def _compile(source: str, lib: Path, command: list) -> None:
    """Compile ``source`` into ``lib``: written to a temporary name and renamed, so a
    concurrent process never loads a partial file."""
    fd, src = tempfile.mkstemp(suffix=".cc", dir=lib.parent)
    with os.fdopen(fd, "w") as f:
        f.write(source)
    partial = f"{src}.so"
    try:
        done = subprocess.run([*command, src, "-o", partial], capture_output=True, text=True,
                              check=False)
        if done.returncode != 0:
            raise RuntimeError(f"the C++ compiler failed ({command[0]}): "
                               f"{done.stderr.strip()[-2000:]}")
        os.replace(partial, lib)
    finally:
        for path in (src, partial):
            if os.path.exists(path):
                os.remove(path)


def _build(source: str, extra_flags: tuple = ()) -> tuple[Path, str, bool]:
    """Compile ``source`` into a shared library (or reuse the cached one): (path, hash,
    whether it was compiled now)."""
    lib, key, command = _locate(source, extra_flags)
    compiled = not lib.exists()
    if compiled:
        _compile(source, lib, command)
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
    lib.mowr_pending.argtypes = [ctypes.c_int64]
    lib.mowr_failed.argtypes = [ctypes.c_int64, ctypes.c_char_p]
    _handler = lib
    return lib


def load_kernel(source: str, symbol: str, *, background: bool = False) -> int:
    """Compile (or reuse) and register the kernel ``symbol`` of ``source``; returns its id for
    the FFI call's ``kernel`` attribute.

    ``background=True``: a kernel that is not in the cache is compiled by a background thread
    and registered when it is done, and the id is returned at once; a call of the kernel waits
    for it in the FFI handler. The C++ compiler then runs while XLA traces and compiles the
    calling program (measured on 2 cores: the bench chunk ready in 2.88-3.15 s instead of
    3.06-3.36 s, 100 followers with one graph in 3.6 s instead of 5.4 s; docs/performance.md).
    If that compile fails, the calls fail with the compiler's message and a later load_kernel
    of the same source raises it (RuntimeError), as a compile in the foreground does at once.
    :func:`wait` waits for the background compiles."""
    with _lock:
        t0 = time.perf_counter()
        fresh_handler = _handler is None
        handler = _ensure_handler()
        handler_s = time.perf_counter() - t0 if fresh_handler else 0.0
        t0 = time.perf_counter()
        lib, key, command = _locate(source)
        kernel_id = int(key[:15], 16)  # 60 bits: a positive int64
        if kernel_id in _failed:
            raise RuntimeError(_failed[kernel_id])
        if kernel_id in _pending:
            return kernel_id
        compiled = not lib.exists()
        if compiled and background:
            global _waits_at_exit
            if not _waits_at_exit:  # after cache_directory's own atexit: runs before it
                atexit.register(wait)
                _waits_at_exit = True
            handler.mowr_pending(kernel_id)
            thread = threading.Thread(target=_compile_in_background, daemon=True,
                                      args=(source, symbol, kernel_id, lib, command, handler_s))
            _pending[kernel_id] = thread
            thread.start()
            return kernel_id
        if compiled:
            _compile(source, lib, command)
        last_build.update(path=str(lib), compiled=compiled,
                          seconds=round(time.perf_counter() - t0, 3),
                          handler_seconds=round(handler_s, 3), background=False)
        if kernel_id not in _loaded:
            _register(handler, kernel_id, ctypes.CDLL(str(lib)), symbol)
        return kernel_id


def _register(handler, kernel_id: int, library, symbol: str) -> None:
    _loaded[kernel_id] = library
    handler.mowr_register(kernel_id, ctypes.cast(getattr(library, symbol), ctypes.c_void_p))


def _compile_in_background(source, symbol, kernel_id, lib, command, handler_s):
    t0 = time.perf_counter()
    try:
        _compile(source, lib, command)
        library = ctypes.CDLL(str(lib))
        getattr(library, symbol)
    except Exception as err:  # noqa: BLE001  (any failure is the calls' error message)
        message = (f"mowr_jax native loop: the kernel could not be built ({err}); "
                   f"SimConfig(kernel='xla') runs XLA's loop instead")
        with _lock:
            _failed[kernel_id] = message
            _pending.pop(kernel_id, None)
        _handler.mowr_failed(kernel_id, message.encode())
        return
    with _lock:
        _register(_handler, kernel_id, library, symbol)
        _pending.pop(kernel_id, None)
        last_build.update(path=str(lib), compiled=True, seconds=round(time.perf_counter() - t0, 3),
                          handler_seconds=round(handler_s, 3), background=True)


def wait() -> None:
    """Wait until the kernels being compiled in the background are registered (or failed)."""
    while True:
        with _lock:
            threads = list(_pending.values())
        if not threads:
            return
        for thread in threads:
            thread.join()
