"""``mowr-jax bench``: the reference workload, JAX engine against the plain numpy implementation.

Workload (issue 2): Example 2, leader + 3 followers, super-twisting observer feeding the
controller, paper_hosm controller, measurement noise and disturbance on, every online metric,
float32, T_s = 1 ms. A team-step is one sampling period of one team. The numpy side is
``mowr_jax.reference.simulate_numpy`` (vectorised over teams, Python loop over samples, float64:
it is the test oracle), run on the same teams for ``--numpy-steps`` samples; rates are per
team-step, so the two are comparable although the horizons differ.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import resource
import sys
import time

import numpy as np

from .. import compile_cache
from ..opcount import arithmetic_bound, loop_operations
from . import requested_devices
from .arguments import Command, add_device_options, positive_int, seconds, team_count


def add_arguments(p) -> None:
    """The options of `bench`."""
    p.add_argument("--teams", type=team_count, default=4096,
                   help="teams of the JAX run (default 4096)")
    p.add_argument("--steps", type=positive_int, default=10_000,
                   help="samples of 1 ms of the JAX run (default 10000)")
    p.add_argument("--numpy-teams", type=team_count, default=4096,
                   help="teams of the numpy run (default 4096)")
    p.add_argument("--numpy-steps", type=positive_int, default=200,
                   help="samples for the (slow) numpy run; its rate is per team-step")
    p.add_argument("--chunk-size", type=positive_int, default=None,
                   help="teams per compiled call (default: 1024 on CPU, fastest measured with "
                        "one device per core; on a GPU or TPU every device's share of the "
                        "teams in one call)")
    p.add_argument("--followers", type=positive_int, default=None, metavar="N",
                   help="N followers of Example 2's robots on a sparse random graph "
                        "(mowr_jax.paper.swarm; default: Example 2's own team of 3 on its "
                        "graph); prints agent-steps/s too")
    p.add_argument("--in-degree", type=float, default=None, metavar="K",
                   help="with --followers: mean follower in-edges per follower, in [1, N - 1] "
                        "(default min(3, N - 1))")
    p.add_argument("--graphs", choices=("shared", "per-team"), default="shared",
                   help="with --followers: one random graph for every team (default; the "
                        "swarm layout then reads neighbours by whole-row gathers) or each team "
                        "its own (per-team gathers, as in a study that draws graphs)")
    p.add_argument("--layout", choices=("auto", "elements", "swarm"), default="auto",
                   help="engine layout (SimConfig.path): auto (default: elements below "
                        "5 followers on the native kernel, 10 on XLA's loop, swarm from "
                        "there), elements or swarm")
    p.add_argument("--kernel", choices=("auto", "native", "xla"), default="auto",
                   help="time loop of the elements layout (SimConfig.kernel): auto (default: "
                        "the native CPU kernel when a C++ compiler is found, with the XLA loop "
                        "timed side by side), native, or xla (XLA's loop alone)")
    p.add_argument("--peer", choices=("numba",), default=None,
                   help="also run the independent numba implementation of the same workload "
                        "(mowr_jax/peers/numba_bench.py, structure-of-arrays blocks of 16 "
                        "teams, one thread per device; needs numba: pip install "
                        "'mowr_jax[numba]') and print the ratio")
    p.add_argument("--effects", type=effects_list, default=(),
                   help="networked and hardware effects switched on at their neutral values "
                        "(to measure what their code costs), comma-separated: offset, "
                        "delay=D (a ring buffer of D samples, every delay 0), sensor, actuator; "
                        "default none (the reference workload)")
    p.add_argument("--compile-each", type=controller_list, default=(), metavar="NAMES",
                   help="also compile, one after another, a fresh program of the Example 2 "
                        "workload for each of these controllers (comma-separated registered "
                        "names, or 'all') and print each compile time: what a study of several "
                        "controllers compiles (with the compile cache on, a second call loads "
                        "them)")
    p.add_argument("--min-time", type=seconds, default=MIN_TIMED_S, metavar="SECONDS",
                   help="repeat each timed run (the whole batch) until this much has been "
                        "timed and report the median (default %(default)s; 0: one run; more: "
                        "steadier rates on a noisy machine); ratios against the numba peer and "
                        "the 3-follower reference of --followers come from at least 3 "
                        "alternated pairs, each side timed this long in all")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_device_options(p)


EFFECTS = ("offset", "delay", "sensor", "actuator")

CPU_CHUNK = 1024

"""bench's default teams per compiled call on CPU (one device per core: a step's working set in
the core's L2 cache). On an accelerator the default is each device's whole share."""

MIN_TIMED_S = 1.0
"""The default of --min-time: a timed run shorter than this is repeated (the whole batch) until
this much has been timed, and its median time is reported: a 3-follower reference of a few
hundredths of a second is otherwise mostly noise next to a swarm run of seconds. Side-by-side
ratios alternate the two workloads (:func:`alternated_pairs`), each side timed this long in
all over at least PEER_PAIRS pairs."""


def effects_list(text: str) -> tuple:
    """'offset,delay=10' -> (('offset', None), ('delay', 10)); refused naming what is valid."""
    out = []
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, _, value = item.partition("=")
        if name not in EFFECTS:
            raise argparse.ArgumentTypeError(f"unknown effect {name!r}; valid: "
                             f"{', '.join(EFFECTS)} (delay=D with D >= 1 samples)")
        if name == "delay":
            if not value.isdigit() or int(value) < 1:
                raise argparse.ArgumentTypeError(f"delay needs its buffer length, delay=D "
                                 f"with an integer D >= 1, got {item!r}")
            out.append((name, int(value)))
        elif value:
            raise argparse.ArgumentTypeError(f"{name} takes no value, got {item!r}")
        else:
            out.append((name, None))
    if len({n for n, _ in out}) != len(out):
        raise argparse.ArgumentTypeError(f"an effect is named twice in {text!r}")
    return tuple(out)


def controller_list(text: str) -> tuple:
    """'all' or 'pid,smc1' -> the registered controller names; refused naming what is valid."""
    from ..paper.examples import CONTROLLER_NAMES

    if text.strip() == "all":
        return CONTROLLER_NAMES
    names = tuple(filter(None, (part.strip() for part in text.split(","))))
    unknown = [n for n in names if n not in CONTROLLER_NAMES]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown controller {unknown[0] if unknown else text!r}"
                                         f"; valid: all, or some of {', '.join(CONTROLLER_NAMES)}")
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"a controller is named twice in {text!r}")
    return names


def compile_each(names, n: int, cfg) -> dict:
    """{controller: {"compile_s", "kernel_from_cache"}}: a fresh program of the Example 2
    workload (``n`` teams, ``cfg``) traced and compiled for each controller, one after another
    (as a study's cells compile)."""
    import jax

    from ..engine import native_build, simulate_chunk
    from ..engine.simulate import has_plant_limits
    from .simulate_cmd import example_batch

    out = {}
    for name in names:
        teams = jax.device_get(example_batch(2, "noise_disturbance", name, n, 0)[1])
        native_build.last_build.clear()
        t0 = time.perf_counter()
        simulate_chunk.lower(teams, cfg, plant_limit=has_plant_limits(teams)).compile()
        native_build.wait()  # the kernel's C++ compile, alongside XLA's: ready to run
        out[name] = {"compile_s": round(time.perf_counter() - t0, 3),
                     "kernel_from_cache": not native_build.last_build.get("compiled", True)}
    return out


def with_neutral_effects(teams, effects):
    """The batch with each effect on at its neutral value (results unchanged, code running)."""
    import equinox as eqx
    import jax.numpy as jnp

    from ..actuators import ActuatorFaults
    from ..engine.team import broadcast_team, take_teams
    from ..network import LinkDelay
    from ..sensors import Sensor

    b = teams.seeds.shape[0]
    one = take_teams(teams, 0)
    n, m = one.n_followers, one.nominal.n_inputs
    values = {"offset": lambda _: jnp.zeros_like(one.x0),
              "delay": lambda d: LinkDelay.uniform(n, 0, max_delay=d),
              "sensor": lambda _: Sensor(one.x0.shape),
              "actuator": lambda _: ActuatorFaults(n, m)}
    for name, value in effects:
        batch = broadcast_team(eqx.tree_at(lambda t, name=name: getattr(t, name), one,
                                           values[name](value), is_leaf=lambda x: x is None), b)
        teams = eqx.tree_at(lambda t, name=name: getattr(t, name), teams, getattr(batch, name),
                            is_leaf=lambda x: x is None)
    return teams


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _machine() -> dict:
    import jax

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    import diffrax
    import equinox

    return {
        "cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
        "jax": jax.__version__, "jaxlib": jax.lib.__version__ if hasattr(jax.lib, "__version__")
        else jax.__version__, "numpy": np.__version__, "diffrax": diffrax.__version__,
        "equinox": equinox.__version__, "devices": [str(d) for d in jax.local_devices()],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def _batch(args, n: int):
    """The bench teams: Example 2, or its robots in a team of --followers N."""
    import equinox as eqx

    from ..engine import broadcast_team
    from ..paper.swarm import swarm_team
    from .simulate_cmd import check_memory, example_batch, team_seeds

    if args.followers is None:
        return example_batch(2, "noise_disturbance", "paper_hosm", n, 0)[1]
    team = swarm_team(args.followers, in_degree=_in_degree(args))
    check_memory(team, n)
    teams = eqx.tree_at(lambda t: t.seeds, broadcast_team(team, n), team_seeds(0, n))
    if args.graphs == "per-team":  # team i on sparse_graph(N, in-degree, seed i)
        a, b = per_team_graphs(args.followers, _in_degree(args), n)
        teams = eqx.tree_at(lambda t: (t.topology.adjacency, t.topology.pinning), teams,
                            (a.astype(teams.topology.adjacency.dtype),
                             b.astype(teams.topology.pinning.dtype)))
    return teams


def per_team_graphs(n: int, in_degree: float, count: int):
    """(adjacency (count, n, n), pinning (count, n)): graph i is paper.swarm.sparse_graph(n,
    in_degree, seed=i)."""
    import jax
    import jax.numpy as jnp

    from ..randomize.graphs import random_topology

    density = 0.0 if n == 1 else (in_degree - 1.0) / (n - 1.0)
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(count))
    return jax.vmap(lambda k: random_topology(k, n, density, 0.0))(keys)


def _in_degree(args) -> float:
    return min(3.0, max(args.followers - 1, 1)) if args.in_degree is None else args.in_degree


def _check_peer(args) -> None:
    """--peer numba: numba installed, and the peer's workload is the default one."""
    if args.peer is None:
        return
    import importlib.util

    if importlib.util.find_spec("numba") is None:
        raise ValueError("--peer numba needs the numba package, which is not installed: "
                         "pip install 'mowr_jax[numba]' (or numba)")
    if args.followers is not None or args.effects or args.float64:
        raise ValueError("--peer numba runs the reference workload only (Example 2, 3 "
                         "followers, float32): drop --followers, --effects and --float64")


PEER_PAIRS = 3
"""Alternated pairs of whole runs (engine and peer; a swarm and its 3-follower reference), at
least this many."""


def alternated_pairs(first, second, min_time: float, pairs: int = PEER_PAIRS):
    """Two workloads timed in pairs, in the order first, second, second, first, first, second,
    ... (a steady drift of the machine's speed cancels over two pairs), at least ``pairs``
    pairs and more until each side has ``min_time`` seconds timed. ``first()`` and ``second()``
    run their whole batch and return the seconds of each run they timed (a list: a side may
    repeat a short run within its turn). Returns (first_s, second_s): per pair, that side's
    seconds per run (the mean of its turn's runs), so a pair's rate ratio is the quotient of
    its two entries; a side's rate is best taken from their median. Two rates measured minutes
    apart give a ratio that says more about the machine's drift than about the code."""
    first_s, second_s, timed = [], [], [0.0, 0.0]
    while len(second_s) < pairs or min(timed) < min_time:
        order = (0, 1) if len(second_s) % 2 == 0 else (1, 0)
        for side in order:
            runs = (first, second)[side]()
            timed[side] += sum(runs)
            (first_s, second_s)[side].append(sum(runs) / len(runs))
    return first_s, second_s


def repeated_runs(run_once, at_least: float) -> list:
    """``run_once()`` (seconds of one whole run) repeated until ``at_least`` seconds have been
    timed, at least once: one turn of a side in :func:`alternated_pairs`."""
    runs = [run_once()]
    while sum(runs) < at_least:
        runs.append(run_once())
    return runs


def _peer_answer(line: str, needs: str) -> tuple[dict, str]:
    """One answer line of the peer subprocess, checked: (answer, "") or ({}, what is wrong).
    ``needs``: "ready" (the first answer) or "run_s" (a run's, a positive finite number of
    seconds, since the pair's ratio divides by it)."""
    try:
        answer = json.loads(line)
    except json.JSONDecodeError:
        return {}, f"an answer that is not JSON: {line.strip()[:120]!r}"
    if "error" in answer:
        return {}, str(answer["error"])
    if needs not in answer:
        return {}, f"an answer without {needs!r}: {line.strip()[:120]!r}"
    if needs == "run_s":
        run_s = answer["run_s"]
        ok = isinstance(run_s, (int, float)) and not isinstance(run_s, bool)
        if not (ok and math.isfinite(run_s) and run_s > 0):
            return {}, f"run_s = {run_s!r}, not a positive number of seconds"
        for key in ("status_ok", "metrics_median"):
            if key not in answer:
                return {}, f"an answer without {key!r}: {line.strip()[:120]!r}"
    return answer, ""


def run_peer(teams: int, steps: int, threads: int, engine_run, min_time: float,
             command: list | None = None) -> dict:
    """The numba peer on the same workload, side by side with the engine: in a subprocess with
    ``threads`` numba threads (mowr_jax/peers/numba_alternate.py: it compiles, then runs its
    whole batch on each request), its runs alternated with the engine's, one at a time.

    Pairs of one whole run each, alternated by :func:`alternated_pairs` (engine, peer, peer,
    engine, ...: at least PEER_PAIRS pairs, and more until each side has ``min_time`` seconds
    timed). ``engine_run()`` runs the engine's whole batch once and returns its seconds.
    Returns the peer's report: compile_s, threads, machine, status_ok and metrics_median (of its
    first run), run_s and engine_run_s (per pair), median_team_steps_per_s,
    engine_team_steps_per_s, pair_ratios (engine rate / peer rate of each pair) and
    ratio_jax_vs_peer, their median. ``command``: the peer's command line (a test's stand-in).
    A peer that fails, or answers what the protocol does not allow (a line that is not JSON, a
    run without a positive ``run_s``), is a RuntimeError naming its exit status, what was wrong
    and the tail of its error output."""
    import subprocess
    import tempfile

    env = {**os.environ, "NUMBA_NUM_THREADS": str(threads)}
    cmd = command or [sys.executable, "-m", "mowr_jax.peers.numba_alternate",
                      "--teams", str(teams), "--steps", str(steps)]
    with tempfile.TemporaryFile("w+") as err, subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, text=True,
            env=env) as proc:

        def ask(word: str | None) -> dict:
            if word is not None:
                proc.stdin.write(word + "\n")
                proc.stdin.flush()
            problem = ""
            for line in proc.stdout:
                if line.startswith("{"):
                    answer, problem = _peer_answer(line, "run_s" if word == "run" else "ready")
                    if not problem:
                        return answer
                    break
            proc.kill()
            proc.wait()
            err.seek(0)
            tail = " ".join(err.read().split()[-40:])
            raise RuntimeError(f"the numba peer failed (exit {proc.returncode}): "
                               + "; ".join(x for x in (problem, tail) if x))

        try:
            report = ask(None)
            answers = []

            def peer_run():
                answers.append(ask("run"))
                return [answers[-1]["run_s"]]

            engine_s, peer_s = alternated_pairs(lambda: [engine_run()], peer_run, min_time)
            first = answers[0]
            proc.stdin.write("quit\n")
            proc.stdin.close()
            proc.wait()
        except BrokenPipeError:
            proc.stdin = None
            ask(None)  # raises with the peer's error output
    work = teams * steps
    ratios = [p / e for e, p in zip(engine_s, peer_s)]  # rate ratio of one pair
    report.pop("ready", None)
    report.update(status_ok=first["status_ok"], metrics_median=first["metrics_median"],
                  run_s=[round(x, 4) for x in peer_s], engine_run_s=[round(x, 4) for x in engine_s],
                  median_team_steps_per_s=work / float(np.median(peer_s)),
                  engine_team_steps_per_s=work / float(np.median(engine_s)),
                  pair_ratios=ratios,
                  ratio_jax_vs_peer=float(np.median(ratios)))
    return report


def _check_swarm_options(args) -> None:
    """--in-degree needs --followers and lies in [1, N - 1] (checked before jax starts)."""
    if args.compile_each and args.followers is not None:
        raise ValueError("--compile-each compiles the Example 2 workload for each controller: "
                         "leave out --followers")
    if args.followers is None:
        if args.in_degree is not None:
            raise ValueError("--in-degree is the graph of --followers N: give --followers too")
        if args.graphs != "shared":
            raise ValueError("--graphs is the graph of --followers N: give --followers too")
        return
    high = max(args.followers - 1, 1)
    if not 1 <= _in_degree(args) <= high:  # NaN fails too
        raise ValueError(f"--in-degree {args.in_degree:g}: a follower hears on average between "
                         f"1 and N - 1 = {high} others for --followers {args.followers}")


def _ops_line(ops: dict) -> str:
    top = ", ".join(f"{k} {v}" for k, v in list(ops["by_opcode"].items())[:4])
    line = (f"{ops['per_iteration']} elementwise operations per team-step in the compiled time "
            f"loop ({ops['counted_in']}; {top}, ...)")
    b = ops["arithmetic_bound"]
    if b is None:
        return line + "; arithmetic bound unknown (no CPU clock in /proc/cpuinfo)"
    return (line + f"; arithmetic bound {b['cores']} cores x {b['ghz']:.2f} GHz x {b['ports']} "
            f"ports x {b['lanes']} float{b['element_bits']} lanes = {b['team_steps_per_s']:.2e} "
            f"team-steps/s, this run {100 * ops['share_of_bound']:.0f} % of it"
            + (" (above it: an FMA does two counted operations, and this CPU may issue more than"
               " 2 vector operations a cycle)" if ops["share_of_bound"] > 1 else ""))


def time_engine(teams, chunks, cfg, devices, min_time: float = MIN_TIMED_S) -> dict:
    """Compile (timed) the chunk program of ``cfg`` for each device and run every chunk (timed;
    the whole run repeated until ``min_time`` seconds have been timed, run_s the median): compile_s,
    run_s, repeats, ok (runs with status ok, first run), layout, compiled. The plant-limit
    flag and the swarm graph layout are decided on the whole batch ``teams`` (host arrays), as
    simulate() decides them, so every chunk's graphs fit."""
    import jax

    from ..engine import native, native_build, simulate_chunk
    from ..engine.config import resolve_path
    from ..engine.simulate import has_plant_limits, swarm_layout

    limit = has_plant_limits(teams)
    path = resolve_path(cfg.path, int(teams.x0.shape[1]), teams.controller, cfg.kernel)
    graph = swarm_layout(teams) if path == "swarm" else None
    native.last_kernel.clear()
    native_build.last_build.clear()
    t0 = time.perf_counter()
    lowered = simulate_chunk.lower(chunks[0], cfg, plant_limit=limit, layout=graph)
    t1 = time.perf_counter()
    compiled = [lowered.compile()]
    t2 = time.perf_counter()
    native_build.wait()  # the kernel's C++ compile, alongside XLA's: ready to run
    compile_s, lower_s, xla_s = time.perf_counter() - t0, t1 - t0, t2 - t1
    for d in devices[1:]:  # one executable per device (the same program, placed on each)
        compiled.append(simulate_chunk.lower(jax.device_put(chunks[0], d), cfg,
                                             plant_limit=limit, layout=graph).compile())
    def run_once():
        t0 = time.perf_counter()
        again = [compiled[c % len(devices)](chunks[c]) for c in range(len(chunks))]
        jax.block_until_ready(again)
        return time.perf_counter() - t0, again

    runs, outs = [], None
    while not runs or sum(runs) < min_time:  # a short run is repeated: the median of them
        seconds, again = run_once()
        runs.append(seconds)
        outs = again if outs is None else outs
    run_s = float(np.median(runs))
    statuses = status_counts(np.concatenate([np.asarray(o[1]).reshape(-1) for o in outs]))
    ok = statuses.get("ok", 0)
    layout = {"path": path}
    if graph is not None:
        layout.update(slots=graph[0], overflow_edges=graph[1], shared_graph=graph[2])
    text = compiled[0].as_text()
    uses_native = native_build.TARGET in text
    kernel = {"loop": "native" if uses_native else "xla", "trace_s": round(lower_s, 3),
              "xla_compile_s": round(xla_s, 3)}
    if uses_native:
        # the program's own kernel: a program traced earlier in this process built none now
        ids = re.findall(r"\bkernel = (-?\d+) : i64", text)
        built = native_build.last_build
        kernel.update(native.kernels.get(int(ids[0]), native.last_kernel) if ids else
                      native.last_kernel, kernel_compile_s=built.get("seconds", 0.0),
                      handler_s=built.get("handler_seconds", 0.0),
                      kernel_from_cache=not built.get("compiled", False),
                      kernel_background=bool(built.get("background", False)))
        # the trace waited for the handler, and for the kernel unless it compiled alongside
        kernel["trace_s"] = round(kernel["trace_s"] - kernel["handler_s"] - (
            0.0 if kernel["kernel_background"] else kernel["kernel_compile_s"]), 3)
    return {"compile_s": compile_s, "run_s": run_s, "repeats": len(runs), "ok": ok,
            "statuses": statuses,
            "layout": layout,
            "compiled": compiled, "kernel": kernel, "run_once": lambda: run_once()[0]}


def status_counts(status) -> dict:
    """{status name: runs} of an array of run statuses, in the order of engine.status.Status."""
    from ..engine.status import STATUS_NAMES

    values, counts = np.unique(np.asarray(status), return_counts=True)
    return {STATUS_NAMES.get(int(v), f"status {int(v)}"): int(c) for v, c in zip(values, counts)}


def status_text(statuses: dict, teams: int) -> str:
    """'status ok 1023/1024; diverged 1': the runs that are not ok are named, never only
    missing from the count."""
    others = "".join(f"; {name} {count}" for name, count in statuses.items() if name != "ok")
    return f"status ok {statuses.get('ok', 0)}/{teams}{others}"


def _repeats(count: int) -> str:
    return f" (median of {count} runs)" if count > 1 else ""


def _layout_line(layout: dict) -> str:
    if layout["path"] != "swarm":
        return f"{layout['path']} (one array per scalar of every follower)"
    how = ("one graph for every team: neighbour reads are whole-row gathers"
           if layout["shared_graph"] else "a graph per team: per-team gathers")
    return (f"swarm (follower axis as an array axis; {layout['slots']} in-edge slots per "
            f"follower + {layout['overflow_edges']} overflow edges per team; {how})")


def _kernel_line(kernel: dict) -> str:
    if kernel["loop"] != "native":
        return (f"XLA's loop (trace {kernel['trace_s']:.2f} s, XLA compile "
                f"{kernel['xla_compile_s']:.2f} s)")
    how = ("from the cache" if kernel["kernel_from_cache"] else
           f"compiled in {kernel['kernel_compile_s']:.2f} s"
           + (" while XLA traced and compiled" if kernel.get("kernel_background") else ""))
    handler = (f"; the FFI handler, once per process, {kernel['handler_s']:.2f} s"
               if kernel["handler_s"] >= 0.05 else "")
    return (f"native CPU kernel, blocks of {kernel['lanes']} teams (C++ {how}; trace "
            f"{kernel['trace_s']:.2f} s, XLA compile {kernel['xla_compile_s']:.2f} s{handler})")


def _cache_line(cache: dict) -> str:
    if cache["dir"] is None:
        return "off (every program compiled afresh)"
    how = ("the benchmark program came from the cache" if cache["new_entries"] == 0 else
           f"{cache['new_entries']} program(s) compiled and stored")
    return f"{cache['dir']} ({how}; {cache['entries']} programs, {cache['megabytes']} MB)"


def run_bench(args) -> int:
    _check_swarm_options(args)
    _check_peer(args)
    import jax

    from ..engine.simulate import swarm_sub_batch
    from ..engine.team import take_teams
    from ..paper.examples import default_config
    from ..reference import simulate_numpy
    from ..reference.adapter import oracle_kwargs
    from .simulate_cmd import example_batch

    if args.float64:
        jax.config.update("jax_enable_x64", True)
    dtype = "float64" if args.float64 else "float32"
    devices = jax.local_devices()
    wanted = requested_devices(args.devices)
    if wanted > len(devices):
        raise ValueError(f"--devices {wanted} but only {len(devices)} local devices")
    devices = devices[:wanted]
    per_device = -(-args.teams // wanted)
    default_chunk = CPU_CHUNK if jax.default_backend() == "cpu" else per_device
    chunk = min(args.chunk_size or default_chunk, per_device)
    n_chunks = -(-args.teams // chunk)
    teams = _batch(args, n_chunks * chunk)
    # on the host: slicing device arrays would compile a small program per leaf (about 1 s)
    teams = jax.device_get(with_neutral_effects(teams, args.effects))
    cfg = default_config(2, n_steps=args.steps, dtype=dtype, chunk_size=chunk,
                         path=args.layout, kernel=args.kernel)
    chunks = [jax.device_put(take_teams(teams, np.arange(c * chunk, (c + 1) * chunk)),
                             devices[c % len(devices)]) for c in range(n_chunks)]

    cache_before = compile_cache.describe()
    timed = time_engine(teams, chunks, cfg, devices, args.min_time)
    compile_s, run_s, ok, compiled = timed["compile_s"], timed["run_s"], timed["ok"], \
        timed["compiled"]
    cache = compile_cache.describe()
    cache["new_entries"] = cache["entries"] - cache_before["entries"]
    team_steps = n_chunks * chunk * args.steps
    n_followers = int(teams.x0.shape[1])
    rate = team_steps / run_s
    reference = None
    if args.followers is not None:  # side by side: the 3-follower workload, same teams, steps
        ref_teams = jax.device_get(example_batch(2, "noise_disturbance", "paper_hosm",
                                                 n_chunks * chunk, 0)[1])
        ref_cfg = cfg.replace(path="auto")
        ref_chunks = [jax.device_put(take_teams(ref_teams, np.arange(c * chunk, (c + 1) * chunk)),
                                     devices[c % len(devices)]) for c in range(n_chunks)]
        # one warm-up run (its status counted); the timing is the alternated turns' below
        ref = time_engine(ref_teams, ref_chunks, ref_cfg, devices, 0.0)
        # the ratio from alternated turns of the two (a short run repeated within its turn):
        # one swarm run of seconds and then the reference's runs of hundredths of a second
        # gave 0.50 and 0.22 for the same code in two commands on a noisy machine
        n_ref = int(ref_teams.x0.shape[1])
        turn = args.min_time / PEER_PAIRS
        swarm_s, ref_s = alternated_pairs(lambda: repeated_runs(timed["run_once"], turn),
                                          lambda: repeated_runs(ref["run_once"], turn),
                                          args.min_time)
        pair_ratios = [n_followers * r / (n_ref * s) for s, r in zip(swarm_s, ref_s)]
        ref_rate = team_steps / float(np.median(ref_s))
        reference = {"followers": n_ref, "layout": ref["layout"],
                     "compile_s": round(ref["compile_s"], 3),
                     "run_s": float(np.median(ref_s)),
                     "team_steps_per_s": ref_rate, "agent_steps_per_s": ref_rate * n_ref,
                     "run_s_per_pair": ref_s,
                     "swarm_run_s_per_pair": swarm_s,
                     "swarm_agent_steps_per_s": team_steps * n_followers
                     / float(np.median(swarm_s)),
                     "pair_ratios": pair_ratios,
                     "agent_steps_ratio": float(np.median(pair_ratios))}
        reference["kernel"] = ref["kernel"]["loop"]
        if ref["kernel"]["loop"] == "native" and timed["kernel"]["loop"] != "native":
            # the swarm ran on XLA's loop (no compiler, or a step the generator refuses): the
            # 3 followers on that loop too
            ref_xla = time_engine(ref_teams, ref_chunks, ref_cfg.replace(kernel="xla"), devices,
                                  args.min_time)
            xla_rate = team_steps / ref_xla["run_s"] * int(ref_teams.x0.shape[1])
            reference["xla_loop_agent_steps_per_s"] = xla_rate
            reference["agent_steps_ratio_vs_xla_loop"] = rate * n_followers / xla_rate

    xla_loop = None
    if timed["kernel"]["loop"] == "native" and args.kernel == "auto":  # side by side
        xla = time_engine(teams, chunks, cfg.replace(kernel="xla"), devices, args.min_time)
        xla_loop = {"compile_s": round(xla["compile_s"], 3), "run_s": round(xla["run_s"], 3),
                    "team_steps_per_s": team_steps / xla["run_s"], "status_ok": xla["ok"]}
        xla_loop["ratio_native_vs_xla"] = rate / xla_loop["team_steps_per_s"]

    each = compile_each(args.compile_each, chunk, cfg) if args.compile_each else None

    # numpy: the same teams, fewer samples (per-team-step rates are compared)
    n_np = min(args.numpy_teams, len(teams.seeds))
    np_cfg = cfg.replace(n_steps=args.numpy_steps, dtype="float64")
    kwargs = oracle_kwargs(take_teams(teams, np.arange(n_np)), np_cfg, record=False)
    t0 = time.perf_counter()
    simulate_numpy(**kwargs)
    np_s = time.perf_counter() - t0
    np_rate = n_np * args.numpy_steps / np_s

    swarm = timed["layout"]["path"] == "swarm"
    lanes = swarm_sub_batch(n_followers, chunk) if swarm else chunk  # teams per loop
    if timed["kernel"]["loop"] == "native":
        counted = timed["kernel"]["operations"]
        ops = {"per_iteration": counted["per_sample"], "by_opcode": counted["by_primitive"],
               "trip_count": None, "counted_in": "native kernel"}
    else:
        ops = loop_operations(compiled[0].as_text(), lanes, n_followers if swarm else None)
        ops["counted_in"] = "optimised HLO"
    from ..engine import native
    from ..xla_flags import cores
    used = len(devices) * (native.threads() if timed["kernel"]["loop"] == "native" else 1)
    bound = arithmetic_bound(ops["per_iteration"], min(used, cores()),  # the cores that ran
                             element_bits=64 if dtype == "float64" else 32)
    ops["arithmetic_bound"] = bound
    ops["share_of_bound"] = rate / bound["team_steps_per_s"] if bound else None

    peer = None
    if args.peer == "numba":  # after the engine, so the two never share the cores
        try:
            peer = run_peer(n_chunks * chunk, args.steps, len(devices), timed["run_once"],
                            args.min_time)
        except RuntimeError as err:  # one line, exit 1 (the engine's numbers are not lost)
            print(f"mowr-jax bench: JAX {rate:.3e} team-steps/s; error: {err}", file=sys.stderr)
            return 1

    report = {
        "workload": ("example 2, 3 followers" if args.followers is None else
                     f"example 2's robots, {n_followers} followers on a sparse random graph "
                     f"(in-degree {_in_degree(args):g})")
                    + ", sto observer, paper_hosm, noise + disturbance, "
                    f"{dtype}, Ts = 1 ms" + (", effects at neutral values: " + ", ".join(
                        n if v is None else f"{n}={v}" for n, v in args.effects)
                        if args.effects else ""),
        "teams": n_chunks * chunk, "steps": args.steps, "chunk_size": chunk,
        "devices": len(devices), "compile_s": round(compile_s, 3), "run_s": round(run_s, 3),
        "repeats": timed["repeats"], "min_time_s": args.min_time,
        "followers": n_followers, "team_steps_per_s": rate,
        "agent_steps_per_s": rate * n_followers, "status_ok": ok, "status": timed["statuses"],
        "numpy_teams": n_np, "numpy_steps": args.numpy_steps, "numpy_s": round(np_s, 3),
        "numpy_team_steps_per_s": np_rate, "ratio_vs_numpy": rate / np_rate,
        "peak_rss_mb": round(_peak_rss_mb(), 1), "compile_cache": cache, "peer": peer,
        "layout": timed["layout"], "graphs": args.graphs if args.followers else "example 2",
        "kernel": {k: v for k, v in timed["kernel"].items() if k != "operations"},
        "xla_loop": xla_loop,
        "reference_3_followers": reference,
        "compile_each": each,
        "operations": ops,
        "machine": _machine(),
    }
    if args.json:
        print(json.dumps(report))
        return 0
    m = report["machine"]
    print(f"mowr-jax bench: {report['workload']}")
    print(f"  machine: {m['cpu']}, {m['cores']} cores; jax {m['jax']}, numpy {m['numpy']}, "
          f"diffrax {m['diffrax']}, equinox {m['equinox']}, python {m['python']}")
    print(f"  devices: {len(devices)} ({', '.join(m['devices'][:len(devices)])}); "
          f"XLA_FLAGS: {m['xla_flags'] or '(none)'}")
    print(f"  JAX:   {report['teams']} teams x {args.steps} steps, chunks of {chunk}: "
          f"compile {compile_s:.2f} s, run {run_s:.2f} s{_repeats(timed['repeats'])}, "
          f"{rate:.3e} team-steps/s, "
          f"{rate * n_followers:.3e} agent-steps/s "
          f"({status_text(timed['statuses'], report['teams'])})")
    print(f"  layout: {_layout_line(timed['layout'])}")
    print(f"  time loop: {_kernel_line(report['kernel'])}")
    if xla_loop is not None:
        print(f"  XLA loop side by side (kernel='xla', same teams and steps): compile "
              f"{xla_loop['compile_s']:.2f} s, {xla_loop['team_steps_per_s']:.3e} team-steps/s; "
              f"ratio native / XLA loop: {xla_loop['ratio_native_vs_xla']:.2f}x")
    if reference is not None:
        pairs = len(reference["pair_ratios"])
        print(f"  side by side, Example 2's own 3 followers ({reference['layout']['path']} "
              f"layout, same teams and steps): compile {reference['compile_s']:.2f} s, run "
              f"{reference['run_s']:.3f} s, {reference['team_steps_per_s']:.3e} team-steps/s, "
              f"{reference['agent_steps_per_s']:.3e} agent-steps/s ({reference['kernel']} "
              f"time loop; median of {pairs} turns alternated with {pairs} of the "
              f"{n_followers}-follower runs: {reference['swarm_agent_steps_per_s']:.3e} "
              f"agent-steps/s)")
        print(f"  agent-steps/s ratio {n_followers} / 3 followers: "
              f"{reference['agent_steps_ratio']:.2f} (median of the {pairs} alternated pairs: "
              + ", ".join(f"{r:.2f}" for r in reference["pair_ratios"]) + ")")
        if "xla_loop_agent_steps_per_s" in reference:
            print(f"    the 3 followers on XLA's loop (kernel='xla', the loop the swarm layout "
                  f"ran on): {reference['xla_loop_agent_steps_per_s']:.3e} agent-steps/s; "
                  f"ratio {reference['agent_steps_ratio_vs_xla_loop']:.2f}")
    if each is not None:
        total = sum(e["compile_s"] for e in each.values())
        print(f"  compile of each controller's program (chunks of {chunk}, one after another): "
              + ", ".join(f"{k} {e['compile_s']:.2f} s"
                          + (" (C++ kernel already built)" if e["kernel_from_cache"] else "")
                          for k, e in each.items())
              + f"; {total:.2f} s in all")
    print(f"  operations: {_ops_line(ops)}")
    print(f"  compile cache: {_cache_line(cache)}")
    print(f"  numpy: {n_np} teams x {args.numpy_steps} steps (float64 reference): {np_s:.2f} s, "
          f"{np_rate:.3e} team-steps/s")
    print(f"  ratio JAX / numpy: {report['ratio_vs_numpy']:.1f}x;  peak RSS "
          f"{report['peak_rss_mb']:.0f} MB")
    if peer is not None:
        pairs = len(peer["pair_ratios"])
        print(f"  numba peer (soa-hash, {peer['threads']} threads, numba "
              f"{peer['machine']['numba']}): {peer['teams']} teams x {peer['steps']} steps, "
              f"compile {peer['compile_s']:.1f} s, {peer['median_team_steps_per_s']:.3e} "
              f"team-steps/s (median of {pairs} runs, alternated with {pairs} more of the "
              f"engine's: {peer['engine_team_steps_per_s']:.3e} team-steps/s; status ok "
              f"{peer['status_ok']}/{peer['teams']})")
        print(f"  ratio JAX / numba peer: {peer['ratio_jax_vs_peer']:.2f}x (median of the "
              f"{pairs} alternated pairs: "
              + ", ".join(f"{r:.2f}" for r in peer["pair_ratios"]) + ")")
    return 0


COMMANDS = (Command(
    "bench", help="time the reference workload against numpy",
    description="Example 2 (leader + 3 followers), super-twisting observer, paper_hosm "
                "controller, disturbance and noise on, all online metrics, float32, T_s = 1 ms. "
                "Prints compile time, run time, team-steps/s, peak memory, machine, versions "
                "and XLA flags, and the same workload in the plain numpy implementation with "
                "the ratio.",
    add_arguments=add_arguments, run=run_bench),)
