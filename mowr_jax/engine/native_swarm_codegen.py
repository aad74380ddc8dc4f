"""C++ source for the swarm layout's time loop: one follower's step, looped over the followers.

Why. The swarm layout (swarm.py) holds every per-follower scalar as an (N, B) array and every
team-level scalar as a (B,) array. On XLA's loop each operation streams its (N, B) operand
through memory; at 100 followers a step's arrays no longer fit a core's caches, and a gather
costs XLA CPU 5 to 10 times an elementwise operation (docs/performance.md). Here a block of
LANES teams runs the step as a few loops over its followers, each loop computing a whole run of
per-follower operations in registers, the way the elements kernel (native_codegen.py) keeps a
3-follower team's step in registers.

How. The jaxpr of one step, traced on (N, LANES) per-follower and (LANES,) team-level values,
with the agent-axis operations as the markers of native_swarm.py (``mowr_native_take``,
``_reduce``, ``_edge_take``, ``_edge_add``), is split into *levels*: a value's level is the
number of agent-axis operations its computation must wait for (a neighbour's value can be read
only once every follower has computed it). Level L of a step is

    team-level operations of level L (vectors);
    for each overflow edge e (the edge loop): edge e's values, its gathers of the values of
        its source (finished at an earlier level), its terms added into its receiver's sums;
    for each follower a: the per-follower operations of level L, in registers; own-row reads
        of earlier levels' values from block-local arrays; neighbour reads (gathers) of
        values finished at an earlier level; reductions over the followers accumulated;
        values a later level or a gather needs stored to block-local arrays

and a step has as many levels as its longest chain of agent-axis operations (2 for the
engine's configurations), whatever N. What depends on the parameters only is computed once per
block, before the time loop, with the same rule. The new carry is written to a second arena
(a neighbour's old value stays readable until the step ends), swapped after the step. The
block-local values are held follower by follower (:class:`_Arenas`: one row of slots per
follower, so a loop over the followers reads a few contiguous rows).

The overflow edges are looped over, not repeated: the step is traced (native_swarm.py) for a
team of one overflow edge whose edge-axis operands hold all E edges as (E, 1, LANES) blocks, so
a value of that shape is an *edge* value, computed in the edge loop, held in an edge arena (a
row per edge) where another level or part reads it. The generated code then does not grow with
E (a 12-follower kernel with 44 overflow edges: 533 KB of C++ compiled in 26 s, looped 120 KB
in 5.6 s), and each edge sum's terms are still added in edge order (the same bits).

Values are classified by what they vary over: a *team* value is the same for every follower of
a team (a (LANES,) vector; a per-follower operand broadcast from it costs nothing), an *agent*
value differs between followers; an agent value that is the same for every team (a shared
graph's neighbour lists, (N, 1) inputs) is *shared*, and a gather by a shared index reads whole
rows (one vector load) instead of a lane at a time.

Semantics are the elements kernel's (its expressions are reused): each operation is the one XLA
computes; sums over the followers are accumulated in follower order from 0 (XLA's reduction
order differs: rounding only), edge sums in edge order. Gathered indices are clamped into the
table (the swarm graph builds them in range; a clamp makes a corrupt one a wrong value, never a
read outside the block).
"""

from __future__ import annotations

import collections
import dataclasses

from .native_codegen import (
    _BITS,
    C_TYPES,
    PRELUDE,
    VEC,
    _dtype,
    _emit_jaxpr,
    _Emitter,
    _libm_wrappers,
    _mask_to,
)

GATHERS = r"""
/* lane l of gather_(t, flat) is lane l of row flat[l] / LANES of the table t (flat = row *
   LANES + l: every lane reads its own team's column, so the lanes of a scatter never collide);
   AVX-512's gather and scatter instructions where the vector is one 512-bit register, AVX2's
   gathers where it is one 256-bit register, a lane loop elsewhere (AVX2 has no scatter) */
static inline vi32 lane_iota() { vi32 r; for (int l = 0; l < LANES; ++l) r[l] = l; return r; }
/* noinline, the gather lane loop: inlined at each of a kernel's thousands of neighbour reads it
   cost GCC 10x the compile time (16-byte vectors, 12 followers with delays: 144 s -> 13 s); the
   gather instructions below are inlined. The scatter is inlined: it is written once per edge
   sum, in the edge loop (measured, AVX2, 100 followers, graphs per team: 1.49e7 -> 1.71e7
   agent-steps/s, its C++ compile unchanged) */
template <class V> static __attribute__((noinline)) V gather_(const V* t, vi32 flat) {
  typedef __typeof__(((V){})[0]) E; V r; const E* p = (const E*)t;
  for (int l = 0; l < LANES; ++l) r[l] = p[flat[l]];
  return r; }
template <class V> static inline void scatter_add_(V* t, vi32 flat, V v) {
  typedef __typeof__(((V){})[0]) E; E* p = (E*)t;
  for (int l = 0; l < LANES; ++l) p[flat[l]] += v[l]; }
#if defined(__AVX512F__) && LANES == 16
template <> inline vf32 gather_<vf32>(const vf32* t, vi32 flat) {
  return __builtin_ia32_gathersiv16sf(vf32{}, (const void*)t, flat, (unsigned short)0xFFFF, 4); }
template <> inline vi32 gather_<vi32>(const vi32* t, vi32 flat) {
  return __builtin_ia32_gathersiv16si(vi32{}, (const void*)t, flat, (unsigned short)0xFFFF, 4); }
template <> inline vu32 gather_<vu32>(const vu32* t, vi32 flat) {
  return (vu32)gather_<vi32>((const vi32*)t, flat); }
template <> inline void scatter_add_<vf32>(vf32* t, vi32 flat, vf32 v) {
  __builtin_ia32_scattersiv16sf((void*)t, (unsigned short)0xFFFF, flat, gather_(t, flat) + v, 4); }
template <> inline void scatter_add_<vi32>(vi32* t, vi32 flat, vi32 v) {
  __builtin_ia32_scattersiv16si((void*)t, (unsigned short)0xFFFF, flat, gather_(t, flat) + v, 4); }
#endif
#if defined(__AVX512F__) && LANES == 8
typedef long long v8di_ __attribute__((vector_size(64)));
template <> inline vf64 gather_<vf64>(const vf64* t, vi32 flat) {
  return __builtin_ia32_gathersiv8df(vf64{}, (const void*)t, flat, (unsigned char)0xFF, 8); }
template <> inline vi64 gather_<vi64>(const vi64* t, vi32 flat) {
  return (vi64)__builtin_ia32_gathersiv8di(v8di_{}, (const void*)t, flat, (unsigned char)0xFF, 8); }
template <> inline void scatter_add_<vf64>(vf64* t, vi32 flat, vf64 v) {
  __builtin_ia32_scattersiv8df((void*)t, (unsigned char)0xFF, flat, gather_(t, flat) + v, 8); }
#endif
#if !defined(__AVX512F__) && defined(__AVX2__) && LANES == 8
template <> inline vf32 gather_<vf32>(const vf32* t, vi32 flat) {
  return __builtin_ia32_gathersiv8sf(vf32{}, (const float*)t, flat, (vf32)(vi32{} - 1), 4); }
template <> inline vi32 gather_<vi32>(const vi32* t, vi32 flat) {
  return __builtin_ia32_gathersiv8si(vi32{}, (const int*)t, flat, vi32{} - 1, 4); }
template <> inline vu32 gather_<vu32>(const vu32* t, vi32 flat) {
  return (vu32)gather_<vi32>((const vi32*)t, flat); }
#endif
#if !defined(__AVX512F__) && defined(__AVX2__) && LANES == 4
typedef long long v4di_ __attribute__((vector_size(32)));
template <> inline vf64 gather_<vf64>(const vf64* t, vi32 flat) {
  return __builtin_ia32_gathersiv4df(vf64{}, (const double*)t, flat, (vf64)(vi64{} - 1), 8); }
template <> inline vi64 gather_<vi64>(const vi64* t, vi32 flat) {
  return (vi64)__builtin_ia32_gathersiv4di(v4di_{}, (const long long*)t, flat, v4di_{} - 1, 8); }
#endif
"""

DELAYED_READ_ONE_GATHER = True
"""A per-lane delayed read (a lag per team) from H tables held in one arena: one gather at each
lane's own table's element, instead of one gather per table and a select chain (the same
element, so the same bits; tests/test_native_swarm.py switches it off to compare)."""

MARKERS = ("mowr_native_take", "mowr_native_reduce", "mowr_native_edge_take",
           "mowr_native_edge_add")
"""The agent-axis primitives a swarm step is traced with (native_swarm.py)."""

_REDUCE_INIT = {"sum": "0", "max": None, "all": "-1", "any": "0"}
_INT_MIN = {"int32": "(-2147483647 - 1)", "int64": "(-9223372036854775807LL - 1)",
            "uint32": "0", "uint64": "0"}
"""The start of an integer max over the followers (a float max starts at -inf)."""


@dataclasses.dataclass
class _Node:
    """One value of the step: an input, an expression, or an agent-axis operation."""
    name: str
    dtype: str
    kind: str  # "input", "elem", "take", "reduce", "edge_take", "edge_add"
    agent: bool  # differs between the followers of a team
    lanes: bool  # differs between the teams of a block
    variant: bool  # changes from sample to sample
    edge: bool = False  # differs between the overflow edges of a team (the edge loop's values)
    deps: list = dataclasses.field(default_factory=list)  # names it reads on its own row
    tables: list = dataclasses.field(default_factory=list)  # names it gathers from
    lines: list = dataclasses.field(default_factory=list)  # an expression's declaration
    args: dict = dataclasses.field(default_factory=dict)


class _SwarmEmitter(_Emitter):
    """Records the step as nodes (scheduled into levels afterwards) instead of statements."""

    def __init__(self, lanes: int, n: int, edges: int | None = None):
        super().__init__(variant=set(), lanes=lanes)
        self.n, self.edges = n, edges
        self.nodes: dict[str, _Node] = {}
        self.order: list[str] = []
        self.extra = {"mowr_native_take": _emit_take, "mowr_native_edge_take": _emit_take,
                      "mowr_native_reduce": _emit_reduce, "mowr_native_edge_add": _emit_edge_add,
                      "broadcast_in_dim": _emit_structural, "reshape": _emit_structural,
                      "squeeze": _emit_structural}

    def check_shape(self, aval):
        edge = () if self.edges is None else ((self.edges, 1, self.lanes),)
        if tuple(aval.shape) not in ((), (self.lanes,), (self.n, self.lanes), (self.n, 1)) + edge:
            raise NotImplementedError(
                f"native swarm kernel: a value of shape {aval.shape} (only (), ({self.lanes},), "
                f"({self.n}, {self.lanes}), ({self.n}, 1) and (E, 1, {self.lanes}) for the E "
                f"overflow edges are supported)")

    def input(self, name: str, dtype: str, agent: bool, lanes: bool, variant: bool,
              edge: bool = False):
        self.nodes[name] = _Node(name, dtype, "input", agent, lanes, variant, edge)

    def _node(self, kind: str, dtype: str, key, deps, tables=(), agent=None, edge=None,
              **args) -> str:
        if key in self.known:
            return self.known[key]
        name = f"v{self.count}"
        self.count += 1
        names = [d for d in list(deps) + list(tables) if d in self.nodes]
        info = [self.nodes[d] for d in names]
        own = [self.nodes[d] for d in deps if d in self.nodes]
        node = _Node(name, dtype, kind,
                     agent=any(x.agent for x in own) if agent is None else agent,
                     lanes=any(x.lanes for x in info), variant=any(x.variant for x in info),
                     edge=any(x.edge for x in own) if edge is None else edge,
                     deps=[d for d in deps if d in self.nodes],
                     tables=[t for t in tables if t in self.nodes], args=args)
        if node.agent and node.edge:
            raise NotImplementedError("native swarm kernel: a value that varies over both the "
                                      "followers and the overflow edges")
        self.nodes[name] = node
        self.order.append(name)
        self.known[key] = name
        return name

    def fresh(self, dtype: str, expr: str, lanewise: str | None = None, copy: bool = False,
              counted: bool = True) -> str:
        name = self._node("elem", dtype, (dtype, expr, lanewise), self.ops, op=self.op,
                          free=not counted)
        node = self.nodes[name]
        if not node.lines:
            node.lines = [f"{VEC[dtype]} {name} = {expr};"]
            if lanewise:
                node.lines.append(
                    f"for (int i = 0; i < LANES; ++i) {name}[i] = {lanewise}({name}[i]);")
        return name


def _is_agent_shape(aval, n: int) -> bool:
    return len(aval.shape) == 2 and aval.shape[0] == n


def _emit_structural(em: _SwarmEmitter, eqn, ops):
    """broadcast_in_dim / reshape / squeeze: the same value, if no follower axis is moved."""
    src, dst = eqn.invars[0].aval, eqn.outvars[0].aval
    em.check_shape(dst)
    if len(dst.shape) == 3 or len(src.shape) == 3:  # an edge loop's (E, 1, L) values
        same = tuple(src.shape) == tuple(dst.shape)  # an edge value as it is
        from_team = len(src.shape) == 0 or (  # a team value, the same for every edge
            len(src.shape) == 1 and eqn.primitive.name == "broadcast_in_dim"
            and tuple(eqn.params["broadcast_dimensions"]) == (2,))
        ok = same or (len(dst.shape) == 3 and from_team)
        if not ok:
            raise NotImplementedError(f"native swarm kernel: {eqn.primitive.name} from "
                                      f"{src.shape} to {dst.shape} (edge values)")
        return list(ops)
    ok = _is_agent_shape(dst, em.n) if _is_agent_shape(src, em.n) else (
        len(dst.shape) < 2 or eqn.primitive.name != "broadcast_in_dim" or len(src.shape) == 0
        or tuple(eqn.params["broadcast_dimensions"]) == (1,))
    if not ok:
        raise NotImplementedError(f"native swarm kernel: {eqn.primitive.name} from {src.shape} "
                                  f"to {dst.shape} moves the follower axis")
    return list(ops)


def _emit_take(em: _SwarmEmitter, eqn, ops):
    depth = int(eqn.params["depth"])
    tables, lag, index = ops[:depth], ops[depth], ops[depth + 1]
    kind = "take" if eqn.primitive.name == "mowr_native_take" else "edge_take"
    if any(t not in em.nodes for t in tables):
        raise NotImplementedError("native swarm kernel: a gather from a constant table")
    dtype = _dtype(eqn.outvars[0].aval)
    return [em._node(kind, dtype, (kind, tuple(tables), lag, index), [lag, index], tables,
                     agent=kind == "take", edge=len(eqn.outvars[0].aval.shape) == 3, lag=lag,
                     index=index)]


def _emit_reduce(em: _SwarmEmitter, eqn, ops):
    op = eqn.params["op"]
    dtype = _dtype(eqn.outvars[0].aval)
    if op == "max" and not (dtype.startswith("float") or dtype in _INT_MIN):
        raise NotImplementedError(f"native swarm kernel: a max over followers of {dtype}")
    return [em._node("reduce", dtype, ("reduce", op, ops[0]), [ops[0]], agent=False, op=op,
                     x=ops[0])]


def _emit_edge_add(em: _SwarmEmitter, eqn, ops):
    edges = len(ops) // 2
    values, index = ops[:edges], ops[edges:]
    dtype = _dtype(eqn.outvars[0].aval)
    return [em._node("edge_add", dtype, ("edge_add", tuple(ops)), ops, agent=True, edge=False,
                     values=values, index=index)]


# ------------------------------------------------------------------------------- schedule


class _Schedule:
    """Levels of the nodes of one part of the step (hoisted or per sample), see the module
    docstring. Nodes of other parts are available at level 0."""

    def __init__(self, nodes: dict, names: list[str]):
        self.nodes, self.names = nodes, names
        self.level: dict[str, int] = {}
        ready: dict[str, int] = {}  # the level from which any follower's value can be gathered
        lv = lambda d: self.level.get(d, 0)
        rd = lambda d: ready.get(d, 0)
        for name in names:
            node = nodes[name]
            if node.kind == "elem":
                level = max((lv(d) for d in node.deps), default=0)
                ready[name] = level + 1
            elif node.kind in ("take", "edge_take"):
                # an edge loop's gather of an edge sum waits for the loop that sums it
                late = [node.edge and nodes[t].kind == "edge_add" for t in node.tables]
                level = max([rd(t) + wait for t, wait in zip(node.tables, late)]
                            + [lv(d) for d in node.deps])
                ready[name] = level + 1
            elif node.kind == "reduce":
                level = lv(node.args["x"]) + 1
                ready[name] = level + 1
            else:  # edge_add: an array, complete before its level's loop
                level = max((lv(d) for d in node.deps), default=0)
                ready[name] = level
            self.level[name] = level
        self.depth = max(self.level.values(), default=-1) + 1

    def in_loop(self, name: str) -> bool:
        """Computed per follower inside its level's loop."""
        node = self.nodes[name]
        return node.kind == "take" or (node.kind == "elem" and node.agent)

    def in_edge_loop(self, name: str) -> bool:
        """Computed per overflow edge inside its level's edge loop (an edge value, or an edge
        sum of edge values, summed there)."""
        node = self.nodes[name]
        return node.edge or (node.kind == "edge_add" and any(self.nodes[d].edge
                                                             for d in node.deps))


ALIGN = 64
"""Bytes to which every arena's start is aligned at least (a cache line), more if a vector is
wider."""


class _Arenas:
    """Where the block-local per-follower values live: four arenas (parameters ``AP``, held
    values ``AM``, the current and the next carry ``cur`` / ``nxt``), each a row of values per
    follower, so that one follower's values are contiguous (a loop over the followers then
    streams a few rows, not one array per value: measured faster than separate arrays at 100
    followers, docs/performance.md). A value takes one vector of the block (``lanes`` x its
    element size), at an offset that is a multiple of that size (the vector types' alignment);
    rows are packed: with 32-byte vectors a row of 64-byte slots was twice the memory, and a
    100-follower shared-graph kernel ran at 3.3e7 instead of 4.0e7 agent-steps/s on an AVX2
    CPU (medians, docs/performance.md)."""

    def __init__(self, nodes: dict, lanes: int):
        self.nodes = nodes
        self.lanes = lanes
        self.place: dict[str, tuple[str, int]] = {}
        self.used = {"AP": 0, "AM": 0, "cur": 0, "EP": 0, "AE": 0}  # EP, AE: a row per edge
        self.widest = dict.fromkeys(self.used, 4 * lanes)

    def size(self, name: str) -> int:
        """Bytes of one vector of ``name``."""
        return self.lanes * _BITS[self.nodes[name].dtype] // 8

    def add(self, name: str, arena: str):
        size = self.size(name)
        off = -(-self.used[arena] // size) * size  # aligned to the vector's size
        self.place[name] = (arena, off)
        self.used[arena] = off + size
        self.widest[arena] = max(self.widest[arena], size)

    def stride(self, arena: str) -> int:
        arena = "cur" if arena == "nxt" else arena
        wide = self.widest[arena]  # a multiple of every size in the row: rows stay aligned
        return max(-(-self.used[arena] // wide) * wide, wide)

    def align(self) -> int:
        """The alignment of every arena's start: a cache line, or the widest vector."""
        return max(ALIGN, *self.widest.values())

    def bytes(self, arena: str, rows: int) -> int:
        """The arena's size for ``rows`` rows, rounded up to align() (the next one's start)."""
        return -(-rows * self.stride(arena) // self.align()) * self.align()

    def at(self, name: str, row: str, next_carry: bool = False) -> str:
        """The value of follower ``row`` (an lvalue)."""
        arena, off = self.place[name]
        arena = "nxt" if next_carry else arena
        vec = VEC[self.nodes[name].dtype]
        return f"(*({vec}*)({arena} + (int64_t)({row}) * {self.stride(arena)} + {off}))"

    def flat(self, name: str, rows: str) -> tuple[str, str]:
        """(base pointer, vi32 flat element index) of lane l of rows ``rows`` (a vi32)."""
        arena, off = self.place[name]
        vec = VEC[self.nodes[name].dtype]
        size = _BITS[self.nodes[name].dtype] // 8
        return (f"(({vec}*)({arena} + {off}))",
                f"{rows} * splat<vi32>({self.stride(arena) // size}) + lane_iota()")


def _operand(name: str) -> str:
    return name if name.isidentifier() else f"({name})"


def _gather(nodes: dict, arenas: _Arenas, node: _Node, n: int, out: str, indent: str
            ) -> list[str]:
    """Lines computing ``out`` = row ``lag * n + index`` of the stacked tables (H of them,
    newest first), clamped into them: a whole row (one vector) when the index and lag are the
    same for every team of the block, else a gather, lane by lane: one when every table is a
    block-local array (each lane at its own table's element: DELAYED_READ_ONE_GATHER), else one
    per table and a select. A team-level table is the same in every row."""
    tables, lag, index = node.tables, node.args["lag"], node.args["index"]
    vec, depth = VEC[node.dtype], len(tables)
    shared = not any(nodes[d].lanes for d in (lag, index) if d in nodes)
    if shared:
        def pick(h):
            t = tables[h]
            return arenas.at(t, f"r - {h * n}") if nodes[t].agent else _operand(t)

        expr = pick(depth - 1)
        for h in range(depth - 2, -1, -1):
            expr = f"(r < {(h + 1) * n} ? {pick(h)} : {expr})"
        row = (f"(int64_t){_operand(lag)}[0] * {n} + " if depth > 1 else "") + \
            f"(int64_t){_operand(index)}[0]"
        clamp = f"r = r < 0 ? 0 : (r > {depth * n - 1} ? {depth * n - 1} : r);"
        return [f"{indent}{vec} {out};",
                f"{indent}{{ int64_t r = {row}; {clamp} {out} = {expr}; }}"]
    clamp = lambda x, hi: f"vmin(vmax({x}, splat<vi32>(0)), splat<vi32>({hi}))"
    row = (f"{_operand(lag)} * splat<vi32>({n}) + " if depth > 1 else "") + _operand(index)
    lines = [f"{indent}{vec} {out};", f"{indent}{{ vi32 r = {clamp(row, depth * n - 1)};"]
    if DELAYED_READ_ONE_GATHER and depth > 1 and all(
            nodes[t].agent and t in arenas.place for t in tables):
        # a delayed read: each lane's table chosen by its row (integer selects), then ONE
        # gather of the element the select chain below reads from that table (one gather per
        # table there); tables in several arenas are addressed from AP, the start of the block's
        # allocation (cur and nxt swap, so their distance from AP is read at run time)
        size = _BITS[node.dtype] // 8
        arena_of = {arenas.place[t][0] for t in tables}
        single = len(arena_of) == 1
        base = next(iter(arena_of)) if single else "AP"

        def element(h):  # table h's first element, in elements from base
            arena, off = arenas.place[tables[h]]
            return str(off // size) if single else \
                f"(int32_t)(({arena} - AP) / {size}) + {off // size}"

        def stride(h):  # table h's row stride, in elements
            return arenas.stride(arenas.place[tables[h]][0]) // size

        def chosen(value):  # a vi32: value(h) of the table h that each lane's row r lies in
            expr = f"splat<vi32>({value(depth - 1)})"
            for h in range(depth - 2, -1, -1):
                expr = f"((r < splat<vi32>({(h + 1) * n})) ? splat<vi32>({value(h)}) : {expr})"
            return expr

        offset, start = chosen(element), chosen(lambda h: h * n)
        row_stride = chosen(stride) if len({stride(h) for h in range(depth)}) > 1 else \
            f"splat<vi32>({stride(0)})"
        lines.append(f"{indent}  vi32 o = {offset}; vi32 s = {start}; vi32 st = {row_stride};")
        lines.append(f"{indent}  {out} = gather_((({vec}*){base}), (r - s) * st + o + "
                     f"lane_iota()); }}")
        return lines

    def pick(h):
        t = tables[h]
        if not nodes[t].agent:
            return _operand(t)
        local = "r" if depth == 1 else clamp(f"r - splat<vi32>({h * n})", n - 1)
        base, flat = arenas.flat(t, f"({local})")
        return f"gather_({base}, {flat})"

    expr = pick(depth - 1)
    for h in range(depth - 2, -1, -1):
        expr = f"({_mask_to(f'(r < splat<vi32>({(h + 1) * n}))', node.dtype)} ? {pick(h)} : {expr})"
    lines.append(f"{indent}  {out} = {expr}; }}")
    return lines


def _needs_array(nodes: dict, parts: list[_Schedule], outputs: set) -> set:
    """Values that must be held in a block-local array: agent values read by another level
    or part, gathered, or in ``outputs`` (read after the levels); edge values read by another
    level or part."""
    where = {}
    for part_index, part in enumerate(parts):
        for name in part.names:
            where[name] = (part_index, part.level[name])
    need = set()
    for part_index, part in enumerate(parts):
        for name in part.names:
            node = nodes[name]
            need.update(t for t in node.tables if nodes[t].agent)
            if node.kind in ("elem", "take"):
                for d in node.deps:
                    dn = nodes[d]
                    if dn.agent and dn.kind != "input" and where.get(d) != (part_index,
                                                                           part.level[name]):
                        need.add(d)
            for d in node.deps:  # edge values read by another level or part
                if nodes[d].edge and nodes[d].kind != "input" and where.get(d) != (
                        part_index, part.level[name]):
                    need.add(d)
    need.update(x for x in outputs if x in nodes and nodes[x].agent)
    return {x for x in need if nodes[x].kind not in ("input", "edge_add")}


def _scatter(nodes: dict, arenas: _Arenas, name: str, value: str, index: str, n: int,
             indent: str) -> str:
    """The statement adding ``value`` into row ``index`` of the edge sum ``name``."""
    if not (index in nodes and nodes[index].lanes):
        clamp = f"r = r < 0 ? 0 : (r > {n - 1} ? {n - 1} : r);"
        return (f"{indent}{{ int64_t r = (int64_t){_operand(index)}[0]; "
                f"{clamp} {arenas.at(name, 'r')} += {_operand(value)}; }}")
    # lane l adds into its own column: no two lanes collide
    rows = f"vmin(vmax({_operand(index)}, splat<vi32>(0)), splat<vi32>({n - 1}))"
    base, flat = arenas.flat(name, rows)
    return f"{indent}scatter_add_({base}, {flat}, {_operand(value)});"


def _edge_loop(nodes: dict, arenas: _Arenas, names: list[str], arrays: set, n: int,
               edges: int, indent: str) -> list[str]:
    """One loop over the overflow edges computing ``names`` (edge values, gathers and the
    terms of edge sums, in order: edge e's terms are added before edge e + 1's, the order of
    the unrolled sums) for edge ``e``; edge values of other levels or parts come from (and
    those read there go to) the edge arenas."""
    body, loaded = [], {x for x in names if nodes[x].kind != "edge_add"}
    for name in names:
        for d in nodes[name].deps:
            if d not in loaded and nodes[d].edge:
                body.append(f"  {VEC[nodes[d].dtype]} {d} = {arenas.at(d, 'e')};")
                loaded.add(d)
    for name in names:
        node = nodes[name]
        if node.kind == "elem":
            body += ["  " + line for line in node.lines]
        elif node.kind == "edge_take":
            body += _gather(nodes, arenas, node, n, name, "  ")
        else:
            body += [_scatter(nodes, arenas, name, value, index, n, "  ")
                     for value, index in zip(node.args["values"], node.args["index"])]
    body += [f"  {arenas.at(x, 'e')} = {x};" for x in names if x in arrays]
    return ([f"{indent}for (int e = 0; e < {edges}; ++e) {{"] + [indent + line for line in body]
            + [f"{indent}}}"])


def _emit_part(nodes: dict, arenas: _Arenas, part: _Schedule, arrays: set, n: int, indent: str,
               stores: dict, edges: int = 0) -> list[str]:
    """The statements of one part (hoisted, or one sample), level by level. ``stores``: name
    -> [array] the new carry's arrays an in-loop value is written to; ``edges``: the E of the
    edge loops."""
    lines = []
    by_level = collections.defaultdict(list)
    for name in part.names:
        by_level[part.level[name]].append(name)
    reduces_of = collections.defaultdict(list)  # input level -> reduce nodes accumulated there
    for name in part.names:
        if nodes[name].kind == "reduce":
            reduces_of[part.level[name] - 1].append(name)
    for level in range(part.depth):
        names = by_level[level]
        in_loop = [x for x in names if part.in_loop(x)]
        for name in names:
            node = nodes[name]
            if part.in_loop(name) or node.kind == "reduce" or node.edge:
                continue
            if node.kind == "elem":
                lines += [indent + line for line in node.lines]
            elif node.kind == "edge_take":
                lines += _gather(nodes, arenas, node, n, name, indent)
            else:  # edge_add: an array, zeroed then summed into in edge order
                vec = VEC[node.dtype]
                lines.append(f"{indent}for (int a = 0; a < {n}; ++a) {arenas.at(name, 'a')} = "
                             f"splat<{vec}>(0);")
                if part.in_edge_loop(name):
                    continue  # summed in the edge loop below
                lines += [_scatter(nodes, arenas, name, value, index, n, indent)
                          for value, index in zip(node.args["values"], node.args["index"])]
        looped = [x for x in names if part.in_edge_loop(x)]
        if looped:
            lines += _edge_loop(nodes, arenas, looped, arrays, n, edges, indent)
        reduces = reduces_of[level]
        for name in reduces:
            node = nodes[name]
            vec = VEC[node.dtype]
            init = _REDUCE_INIT[node.args["op"]]
            if init is None and node.dtype in _INT_MIN:  # an integer max starts at the least
                init = _INT_MIN[node.dtype]
            elif init is None:
                init = "-" + ("__builtin_inff()" if node.dtype == "float32" else "__builtin_inf()")
            lines.append(f"{indent}{vec} {name} = splat<{vec}>({init});")
        if not (in_loop or reduces):
            continue
        body, loaded = [], set(in_loop)
        for name in in_loop + [nodes[r].args["x"] for r in reduces]:
            deps = nodes[name].deps if name in in_loop else [name]
            for d in deps:
                dn = nodes[d]
                if d not in loaded and dn.agent:
                    body.append(f"  {VEC[dn.dtype]} {d} = {arenas.at(d, 'a')};")
                    loaded.add(d)
        for name in in_loop:
            node = nodes[name]
            if node.kind == "take":
                body += _gather(nodes, arenas, node, n, name, "  ")
            else:
                body += ["  " + line for line in node.lines]
        for name in reduces:
            node = nodes[name]
            x, op = node.args["x"], node.args["op"]
            expr = {"sum": f"{name} + {_operand(x)}", "max": f"vmax({name}, {_operand(x)})",
                    "all": f"{name} & {_operand(x)}", "any": f"{name} | {_operand(x)}"}[op]
            body.append(f"  {name} = {expr};")
        body += [f"  {arenas.at(x, 'a')} = {x};" for x in in_loop if x in arrays]
        body += [f"  {arenas.at(target, 'a', next_carry=True)} = {x};"
                 for x in in_loop for target in stores.get(x, ())]
        lines.append(f"{indent}for (int a = 0; a < {n}; ++a) {{")
        lines += [indent + line for line in body]
        lines.append(f"{indent}}}")
    return lines


def swarm_kernel_source(closed_jaxpr, n_params: int, n_obs: int, n: int, symbol: str
                        ) -> tuple[str, dict]:
    """C++ source of ``extern "C" void symbol(batch, first, last, n_steps, every, ins, outs)``
    for the jaxpr of ``step(*params, *carry, k) -> (*carry, *obs)`` traced on (n, lanes)
    per-follower, (n, 1) shared per-follower (parameters only) and (lanes,) team-level
    operands, with the agent-axis markers (module docstring).

    Calling convention (native_codegen.kernel_source's, with a follower axis): a per-follower
    input or output is an (n, batch) array (row a, team t at a * batch + t), a shared one an
    (n,) array, a team-level one a (batch,) array; observed values are (n_steps / every, n,
    batch) or (n_steps / every, batch).

    Also returns the operation count of one team-step (per-follower operations counted n
    times): {"per_sample", "by_primitive", "hoisted", "levels"}. Raises NotImplementedError for
    what the generator does not support."""
    jaxpr = closed_jaxpr.jaxpr
    invars = jaxpr.invars
    n_carry = len(invars) - n_params - 1
    if n_carry < 0 or n_carry + n_obs != len(jaxpr.outvars):
        raise ValueError("native swarm kernel: the step must map (params, carry, k) to "
                         "(carry, obs)")
    lanes = next(v.aval.shape[-1] for v in invars if len(v.aval.shape) >= 1
                 and v.aval.shape[-1] != 1)
    edges = next((v.aval.shape[0] for v in invars[:n_params] if len(v.aval.shape) == 3), None)
    em = _SwarmEmitter(lanes, n, edges)
    for v in list(invars[:-1]) + list(jaxpr.outvars):
        em.check_shape(v.aval)
    if any(len(v.aval.shape) == 3 for v in list(invars[n_params:]) + list(jaxpr.outvars)):
        raise NotImplementedError("native swarm kernel: an edge value in the carry or the "
                                  "observed values")
    params = [f"p{j}" for j in range(n_params)]
    carry = [f"c{j}" for j in range(n_carry)]
    shapes = [tuple(v.aval.shape) for v in invars[:-1]]
    for name, v, shape in zip(params + carry, invars[:-1], shapes):
        if name.startswith("c") and shape == (n, 1):
            raise NotImplementedError("native swarm kernel: a shared (n, 1) carry value")
        em.input(name, _dtype(v.aval), agent=len(shape) == 2, lanes=shape[-1:] == (lanes,),
                 variant=name.startswith("c"), edge=len(shape) == 3)
    em.input("kv", "int32", agent=False, lanes=False, variant=True)
    outs = _emit_jaxpr(em, jaxpr, closed_jaxpr.consts, params + carry + ["kv"])
    nodes = em.nodes
    p_types = [nodes[p].dtype for p in params]
    c_types = [nodes[c].dtype for c in carry]
    out_types = [_dtype(v.aval) for v in jaxpr.outvars]
    if out_types[:n_carry] != c_types:
        raise ValueError("native swarm kernel: the step's carry changes dtype")
    agent_carry = [len(s) == 2 for s in shapes[n_params:]]
    obs_agent = [_is_agent_shape(v.aval, n) for v in jaxpr.outvars[n_carry:]]

    hoisted = _Schedule(nodes, [x for x in em.order if not nodes[x].variant])
    sample = _Schedule(nodes, [x for x in em.order if nodes[x].variant])
    # agent carry outputs computed in a loop of the sample part are stored there; the others
    # (and agent observed values) are read after the levels, from an array
    stores = collections.defaultdict(list)
    late = []  # (carry index, output) copied after the sample's levels
    for j, (o, agent) in enumerate(zip(outs[:n_carry], agent_carry)):
        if not agent:
            continue
        if o in nodes and o in sample.level and sample.in_loop(o):
            stores[o].append(f"c{j}")
        else:
            late.append((j, o))
    read_after = {o for o, agent in zip(outs[n_carry:], obs_agent) if agent}
    read_after.update(o for _, o in late)
    arrays = _needs_array(nodes, [hoisted, sample], read_after)

    # block-local rows: agent parameters, held values, current and next agent carry
    arenas = _Arenas(nodes, lanes)
    for p, shape in zip(params, shapes):
        if len(shape) in (2, 3):
            arenas.add(p, "AP" if len(shape) == 2 else "EP")
    for j, c in enumerate(carry):
        if agent_carry[j]:
            arenas.add(c, "cur")
    for name in em.order:
        if name in arrays or nodes[name].kind == "edge_add":
            arenas.add(name, "AE" if nodes[name].edge else "AM")
    sizes = [arenas.bytes(a, n) for a in ("AP", "AM", "cur", "nxt")] + [
        arenas.bytes(a, edges or 0) for a in ("EP", "AE")]

    def load(name, dtype, j, shape):
        vec, ctype = VEC[dtype], C_TYPES[dtype]
        if len(shape) == 1 or shape == ():
            text = f"  {vec} {name} = load<{vec}, {ctype}>(ins[{j}], off);"
            return text + (f" {name} = ({name} != 0);" if dtype == "bool" else "")
        if len(shape) == 3:  # an edge value: (E, batch), row e
            got = f"load<{vec}, {ctype}>(ins[{j}], e * batch + off)"
            got = f"({got} != 0)" if dtype == "bool" else got
            return f"  for (int e = 0; e < {edges}; ++e) {arenas.at(name, 'e')} = {got};"
        target = arenas.at(name, "a")
        if shape == (n, 1):
            value = f"((const {ctype}*)ins[{j}])[a]"
            value = f"-({value} != 0)" if dtype == "bool" else value
            return f"  for (int a = 0; a < {n}; ++a) {target} = splat<{vec}>({value});"
        got = f"load<{vec}, {ctype}>(ins[{j}], a * batch + off)"
        got = f"({got} != 0)" if dtype == "bool" else got  # all bits set for true
        return f"  for (int a = 0; a < {n}; ++a) {target} = {got};"

    def store(j, value, dtype, offset_expr, indent):
        value = f"({value} & 1)" if dtype == "bool" else value
        return f"{indent}store<{VEC[dtype]}, {C_TYPES[dtype]}>(outs[{j}], {offset_expr}, {value});"

    def agent_value(o):  # an output's value for follower a
        if o not in nodes:  # a literal
            return o
        return arenas.at(o, "a") if nodes[o].agent else o

    body = [f'extern "C" void {symbol}(int64_t batch, int64_t first, int64_t last, '
            f"int64_t n_steps, int64_t every, const void* const* ins, void* const* outs) {{",
            f"  char* raw = (char*)__builtin_malloc({sum(sizes)} + {arenas.align()});",
            f"  char* AP = (char*)(((__UINTPTR_TYPE__)raw + {arenas.align() - 1}) & "
            f"~(__UINTPTR_TYPE__){arenas.align() - 1});",
            f"  char* AM = AP + {sizes[0]};", f"  char* cur = AM + {sizes[1]};",
            f"  char* nxt = cur + {sizes[2]};", f"  char* EP = nxt + {sizes[3]};",
            f"  char* AE = EP + {sizes[4]};"]
    body.append("for (int64_t off = first; off + LANES <= last; off += LANES) {")
    body += [load(p, t, j, s) for j, (p, t, s) in enumerate(zip(params, p_types, shapes))]
    body += [load(c, t, n_params + j, s) for j, (c, t, s) in
             enumerate(zip(carry, c_types, shapes[n_params:]))]
    body += _emit_part(nodes, arenas, hoisted, arrays, n, "  ", {}, edges)
    body += ["  for (int32_t k = 0; k < n_steps; ++k) {", "    vi32 kv = splat<vi32>(k);"]
    body += _emit_part(nodes, arenas, sample, arrays, n, "    ", stores, edges)
    if n_obs:
        body.append("    if (every > 0 && k % every == 0) {")
        for j, (o, t, agent) in enumerate(zip(outs[n_carry:], out_types[n_carry:], obs_agent)):
            if agent:
                body.append(f"      for (int a = 0; a < {n}; ++a) " + store(
                    n_carry + j, agent_value(o), t, f"((k / every) * {n} + a) * batch + off",
                    ""))
            else:
                body.append(store(n_carry + j, o, t, "(k / every) * batch + off", "      "))
        body.append("    }")
    for j, o in late:
        body.append(f"    for (int a = 0; a < {n}; ++a) "
                    f"{arenas.at(f'c{j}', 'a', next_carry=True)} = {agent_value(o)};")
    team = [(j, o) for j, (o, agent) in enumerate(zip(outs[:n_carry], agent_carry)) if not agent]
    body += [f"    {VEC[c_types[j]]} t{j} = {o};" for j, o in team]
    body += [f"    c{j} = t{j};" for j, o in team]
    body.append("    { char* t = cur; cur = nxt; nxt = t; }")
    body.append("  }")
    for j, (c, t) in enumerate(zip(carry, c_types)):
        if agent_carry[j]:
            body.append(f"  for (int a = 0; a < {n}; ++a) " + store(j, arenas.at(c, "a"), t,
                                                                    "a * batch + off", ""))
        else:
            body.append(store(j, c, t, "off", "  "))
    body += ["}", "  __builtin_free(raw);", "}"]
    source = (PRELUDE % {"lanes": lanes, "splat": ", ".join(["e"] * lanes),
                         "libm": _libm_wrappers()} + GATHERS
              + "\n".join(body) + "\n")

    per = collections.Counter()
    for name in sample.names:
        node = nodes[name]
        if node.args.get("free"):  # no instruction (a bitcast)
            continue
        key = node.args.get("op", node.kind) if node.kind == "elem" else node.kind
        per[key] += n if (node.agent or node.kind == "reduce") else (edges if node.edge else 1)
    ops = {"per_sample": sum(per.values()), "by_primitive": dict(per.most_common()),
           "hoisted": len(hoisted.names), "levels": sample.depth}
    return source, ops
