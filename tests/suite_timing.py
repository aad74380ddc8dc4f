"""Where the test suite's time goes: a pytest plugin, and its summary (a tool, not a test).

    PYTHONPATH=tests MOWR_JAX_SUITE_TIMING=/tmp/timing python -m pytest -q -p suite_timing
    python tests/suite_timing.py /tmp/timing

Each process (every xdist worker) writes ``<dir>/timing_<worker>.json``: per test its wall time
(s), XLA's backend compiles (s and count, from JAX's monitoring events), tracing and lowering
(s), persistent-cache hits, the C++ kernel compiles (s, count; also when they run in the
background) and the time spent waiting on other subprocesses (the command-line runs of the
tests), and per program name (``jit(...)``) its compiles. The summary prints the totals, the
programs that took longest to compile and the modules by wall time. The events are wall times
of the process that saw them: on a loaded machine they overlap (a background C++ compile runs
while XLA compiles) and do not add up to the suite's time.
"""

from __future__ import annotations

import collections
import json
import os
import subprocess
import sys
import threading
import time

import pytest

_current = {"test": "<collect>"}
_tests = collections.defaultdict(lambda: collections.defaultdict(float))
_programs = collections.defaultdict(lambda: [0, 0.0])
_busy = threading.local()
"""``on`` while a timed call runs in this thread: a subprocess wait inside it (``communicate``
waits itself; the C++ compiler is timed apart) is not counted a second time."""


def _on_duration(event, duration, **kw):
    test = _tests[_current["test"]]
    if event.endswith("backend_compile_duration"):
        test["xla_compile_s"] += duration
        test["xla_compiles"] += 1
        program = _programs[kw.get("fun_name", "?")]
        program[0] += 1
        program[1] += duration
    elif event.endswith("jaxpr_trace_duration"):
        test["trace_s"] += duration
    elif event.endswith("jaxpr_to_mlir_module_duration"):
        test["lower_s"] += duration
    elif event.endswith("cache_retrieval_time_sec"):
        test["cache_hits"] += 1


def _timed_subprocess(method):
    def timed(self, *args, **kwargs):
        if getattr(_busy, "on", False):
            return method(self, *args, **kwargs)
        t0, _busy.on = time.perf_counter(), True
        try:
            return method(self, *args, **kwargs)
        finally:
            _busy.on = False
            _tests[_current["test"]]["subprocess_s"] += time.perf_counter() - t0
    return timed


@pytest.hookimpl(trylast=True)
def pytest_configure(config):
    # here, not at import: tests/conftest.py sets the XLA flags before jax is imported
    from jax._src import monitoring

    from mowr_jax.engine import native_build

    monitoring.register_event_duration_secs_listener(_on_duration)
    compile_kernel = native_build._compile

    def timed_compile(source, lib, command):
        t0, _busy.on = time.perf_counter(), True
        try:
            return compile_kernel(source, lib, command)
        finally:
            _busy.on = False
            test = _tests[_current["test"]]
            test["cxx_s"] += time.perf_counter() - t0
            test["cxx_compiles"] += 1

    native_build._compile = timed_compile
    subprocess.Popen.communicate = _timed_subprocess(subprocess.Popen.communicate)
    subprocess.Popen.wait = _timed_subprocess(subprocess.Popen.wait)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _current["test"] = item.nodeid
    t0 = time.perf_counter()
    yield
    _tests[item.nodeid]["wall_s"] += time.perf_counter() - t0
    _current["test"] = "<between tests>"


def pytest_unconfigure(config):
    directory = os.environ.get("MOWR_JAX_SUITE_TIMING", ".")
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    if _tests:
        os.makedirs(directory, exist_ok=True)
        with open(os.path.join(directory, f"timing_{worker}.json"), "w") as f:
            json.dump({"tests": _tests, "programs": _programs}, f)


def summary(directory: str) -> str:
    totals, modules = collections.Counter(), collections.defaultdict(collections.Counter)
    programs = collections.defaultdict(lambda: [0, 0.0])
    for name in sorted(os.listdir(directory)):
        if not (name.startswith("timing_") and name.endswith(".json")):
            continue
        with open(os.path.join(directory, name)) as f:
            data = json.load(f)
        for test, values in data["tests"].items():
            totals.update(values)
            modules[test.split("::")[0]].update(values)
        for program, (count, seconds) in data["programs"].items():
            programs[program][0] += count
            programs[program][1] += seconds
    lines = ["totals: " + ", ".join(f"{k} {v:.0f}" for k, v in sorted(totals.items()))]
    lines.append("programs compiled longest (s, count, name):")
    for program, (count, seconds) in sorted(programs.items(), key=lambda p: -p[1][1])[:15]:
        lines.append(f"  {seconds:8.1f} {count:6d}  {program}")
    lines.append("modules (wall, XLA compile (count), trace, C++ (count), subprocesses):")
    for module, v in sorted(modules.items(), key=lambda m: -m[1]["wall_s"]):
        lines.append(f"  {v['wall_s']:7.1f} {v['xla_compile_s']:7.1f} ({int(v['xla_compiles']):4d}) "
                     f"{v['trace_s']:6.1f} {v['cxx_s']:6.1f} ({int(v['cxx_compiles']):3d}) "
                     f"{v['subprocess_s']:6.1f}  {module}")
    return "\n".join(lines)


if __name__ == "__main__":
    print(summary(sys.argv[1] if len(sys.argv) > 1 else "."))
