"""Operation count of a compiled time loop, and the machine's arithmetic bound for it.

``loop_operations`` reads the optimised HLO of a compiled program (``compiled.as_text()``),
finds its ``while`` loops and counts, in each loop body (fusions and called computations
included, each computation once), the elementwise instructions whose shape is one value per
team (``[batch]``): after XLA's common-subexpression elimination and fusion, that is what one
loop iteration computes per team. The engine's time loop runs one sample per iteration, so the
count is the operations per team-step. A multiply-add counts as two (the compiler may contract
it into one FMA instruction, so a run can beat the bound below by up to that factor).

``arithmetic_bound`` turns it into team-steps/s at the machine's peak: cores x clock x vector
ALU ports (2 assumed, as on AVX-512 server cores) x lanes (vector width from the CPU flags /
the run's element width: 32 bits, or 64 for a float64 run) lane-operations per second,
divided by the operations per team-step. A rate's share of that bound says how much of the
run is arithmetic and how much is everything else (dispatch, memory traffic, loop-state
copies). A share above 100 % is possible: besides the
FMAs, AMD's Zen cores issue vector operations to 4 pipes (2 multiply-add, 2 add) where 256-bit
wide (measured on Zen 3: 104-114 % of the bound in some runs).
"""

from __future__ import annotations

import collections
import re

ELEMENTWISE = frozenset("""
    abs add and atan2 cbrt ceil clamp compare convert cosine divide exponential
    exponential-minus-one floor is-finite log log-plus-one logistic maximum minimum multiply
    negate not or popcnt power remainder round-nearest-afz round-nearest-even rsqrt select
    shift-left shift-right-arithmetic shift-right-logical sign sine sqrt subtract tan tanh xor
""".split())
"""HLO opcodes that cost one vector operation per element."""

_HEADER = re.compile(r"^(?:ENTRY )?%?([\w.\-]+) .*\{\s*$")
_INSTRUCTION = re.compile(r"=\s*(\w+)\[([\d,]*)\][^ ]*\s+([\w\-]+)\(")
_CALLS = re.compile(r"(?:calls|body|to_apply|condition|branch_computations)=\{?%?([\w.\-]+)")
_WHILE = re.compile(r"\bwhile\(.*?body=%?([\w.\-]+)(.*)$")
_TRIP = re.compile(r'known_trip_count"\s*:\s*\{\s*"n"\s*:\s*"(\d+)"')


def _computations(hlo_text: str) -> dict[str, list[str]]:
    comps, current = {}, None
    for line in hlo_text.splitlines():
        header = _HEADER.match(line)
        if header and not line.startswith(" "):
            current = header.group(1)
            comps[current] = []
        elif line.startswith("}"):
            current = None
        elif current is not None:
            comps[current].append(line)
    return comps


def _count(comps, name: str, weights: dict, seen: set) -> collections.Counter:
    counts = collections.Counter()
    for line in comps.get(name, ()):
        m = _INSTRUCTION.search(line)
        if m and m.group(3) in ELEMENTWISE and m.group(2) in weights:
            counts[m.group(3)] += weights[m.group(2)]
        for called in _CALLS.findall(line):
            if called not in seen:
                seen.add(called)
                counts += _count(comps, called, weights, seen)
    return counts


def loop_operations(hlo_text: str, batch: int, agents: int | None = None) -> dict:
    """The while loop of the program with the most per-team elementwise operations:
    {"per_iteration": int, "by_opcode": {opcode: count}, "trip_count": int | None}.
    ``batch`` is the team count of the compiled chunk (the length of per-team arrays);
    ``agents``: with the swarm layout's [agents, batch] per-follower arrays, each of their
    instructions counts ``agents`` operations per team."""
    comps = _computations(hlo_text)
    weights = {str(batch): 1}
    if agents:
        weights[f"{agents},{batch}"] = agents
    best = {"per_iteration": 0, "by_opcode": {}, "trip_count": None}
    for comp in comps.values():
        for line in comp:
            m = _WHILE.search(line)
            if not m:
                continue
            counts = _count(comps, m.group(1), weights, {m.group(1)})
            total = sum(counts.values())
            if total > best["per_iteration"]:
                trip = _TRIP.search(m.group(2))
                best = {"per_iteration": total, "by_opcode": dict(counts.most_common()),
                        "trip_count": int(trip.group(1)) if trip else None}
    return best


def _cpu_info() -> tuple[float | None, int]:
    """(clock in GHz or None, vector width in bits) from /proc/cpuinfo (Linux)."""
    ghz, bits = None, 128
    try:
        with open("/proc/cpuinfo") as f:
            text = f.read()
    except OSError:
        return ghz, bits
    mhz = re.search(r"^cpu MHz\s*:\s*([\d.]+)", text, re.M)
    if mhz:
        ghz = float(mhz.group(1)) / 1000.0
    flags = re.search(r"^flags\s*:(.*)$", text, re.M)
    words = set(flags.group(1).split()) if flags else set()
    bits = 512 if "avx512f" in words else 256 if "avx2" in words or "avx" in words else 128
    return ghz, bits


def arithmetic_bound(ops_per_team_step: int, cores: int, ports: int = 2,
                     element_bits: int = 32) -> dict | None:
    """Team-steps/s at the arithmetic peak of ``cores`` cores (module docstring) for values of
    ``element_bits`` (32: float32, 64: float64, half the lanes), or None when the clock is
    unknown or nothing was counted."""
    if element_bits not in (32, 64):
        raise ValueError(f"element_bits={element_bits!r}: 32 (float32) or 64 (float64)")
    ghz, bits = _cpu_info()
    if ghz is None or ops_per_team_step <= 0:
        return None
    lanes = bits // element_bits
    lane_ops = cores * ghz * 1e9 * ports * lanes
    return {"cores": cores, "ghz": ghz, "ports": ports, "vector_bits": bits,
            "element_bits": element_bits, "lanes": lanes,
            "lane_ops_per_s": lane_ops, "team_steps_per_s": lane_ops / ops_per_team_step}
