"""Navigation graph and grid A* on the measured map (EPIC's graph).

The graph has one free-space node per 2.5 x 2.5 x 2 m region of the voxel grid (the safest cell
of the region: largest distance to an occupied cell), plus a history node every 5 m of travel.
Edges join nodes of neighbouring regions (the 8 in-plane and 2 vertical neighbours by default):
the straight segment when it is safe, otherwise a grid A* path restricted to the two regions'
blocks (skipped at C speed when a connected-component label of that box already separates them).
Paths between arbitrary points attach start and goal to nearby nodes (straight segments, or short
grid A* where those are blocked), run one Dijkstra over the graph, also try a direct grid A* for
close goals, and shortcut the result with line-of-sight checks.

`update(map, changed)` is incremental: regions within the safety margin of a changed cell get
their safety mask and node refreshed (a node that is still safe only moves when a clearly safer
cell appears), their edges are recomputed, and every stored edge is revalidated against the new
mask (an edge through a new obstacle is dropped and searched again). Edge searches per update are
capped (`max_edge_searches`), nearest the vehicle first; the rest are queued for later updates.

Safety: a cell is *safe* when it is FREE (unknown and occupied cells are blocked) and its centre
is at least `GraphConfig.safety_margin` from the nearest occupied cell centre (the map's
`occupied_distance`). A point inside a safe cell is then at least margin - sqrt(3)/2 * resolution
from obstacle centres (0.43 m at 0.6 m / 0.2 m). Segments are checked by sampling every
resolution/3.

Frames: world ENU, metres. Grid indices follow the measured map contract: cell (i, j, k) covers
origin + [i, i+1) * resolution per axis. Internally the safe mask is padded with one blocked
cell per side, so 26-neighbour offsets never leave the array; "padded flat" indices refer to it.

Speed (`NavigationGraph.fast_paths`, default on with numba; the reference paths stay selectable
and give the same results, compared in tests and benchmarks/loop_bench.py): segment checks,
region node picks, box connectivity pre-checks and costs_from's Dijkstra are compiled kernels
(wolf_planner/kernels/map.py, kernels/astar.py); start/goal attachments are cached per point until
the node set or safe mask changes (costs_from is called once per cost-matrix row with the same
goals); region refreshes read the map's distance field per cell without a full-grid mask.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass
from itertools import product

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from wolf_planner.compiled import kernel_module, numba_available
from wolf_planner.int_sets import unique_ints
from wolf_planner.voxel_map import FREE, VoxelMap


@dataclass(frozen=True)
class GraphConfig:
    """Navigation graph and A* settings (EPIC defaults)."""

    region_size: tuple[float, float, float] = (2.5, 2.5, 2.0)  # m, one node per region (EPIC)
    safety_margin: float = 0.6  # m, min occupied distance of a traversable cell (EPIC)
    history_spacing: float = 5.0  # m of travel between history nodes (EPIC)
    # m: a node that is still safe moves only if its region's best cell is this much safer
    node_hysteresis: float = 0.2
    edge_max_expansions: int = 4000  # A* expansions for one region-to-region edge
    # region neighbours joined by edges: the 8 in-plane neighbours plus the 2 vertical ones; True
    # adds the 16 z-diagonal ones (26 in all: ~2.6x the edge searches for slightly shorter routes)
    connect_z_diagonals: bool = False
    # grid A* edge searches per update; the rest (farthest from the vehicle first) wait for the next
    # update, so a scan that reveals a large area costs a bounded time. None = no limit
    max_edge_searches: int | None = 300
    attach_radius: float = 4.5  # m, nodes considered when attaching a start/goal point
    attach_k: int = 3  # nearest nodes tried with grid A* when no straight attachment exists
    attach_max_expansions: int = 3000  # A* expansions for one attachment
    # m: goals this close also get a direct grid A* (the graph route detours via region nodes)
    direct_distance: float = 5.0
    direct_max_expansions: int = 5000  # A* expansions for that direct search
    max_expansions: int = 200_000  # A* expansions for `grid_path`
    escape_radius: float = 1.0  # m, search for a safe cell when start/goal lies inside the margin
    # > 1 breaks f ties toward the goal (fewer expansions); the path stays within 1e-6 of optimal
    heuristic_weight: float = 1.0 + 1e-6
    # weighted A* for graph edges and attachments: length <= 1.5x optimal (a few % in practice)
    # for several times fewer expansions; set 1.0 + 1e-6 for exact edge lengths
    edge_heuristic_weight: float = 1.5


@dataclass
class _Edge:
    cost: float  # m, polyline length
    points: np.ndarray  # (K, 3) polyline from the lower node id to the higher one, world m
    cells: np.ndarray  # (C,) padded flat cells the edge runs through (for revalidation)
    straight: bool  # True when the edge is the straight segment between its nodes


class _EdgeCellIndex:
    """Every stored edge's cells in one array, for revalidating all edges with one gather.

    Edges are appended as they are set (a replaced or removed edge's slot goes dead); dead
    slots are compacted away once they are half of all slots. Rebuilding the concatenation
    from the edge dict every update cost 2-8 ms on the bundled scenes."""

    def __init__(self) -> None:
        self.clear()

    def clear(self) -> None:
        self._cells = np.zeros(0, dtype=np.int64)
        self._owner = np.zeros(0, dtype=np.int64)  # slot of each cell
        self._slot_of: dict[tuple[int, int], int] = {}
        self._key_of: list[tuple[int, int] | None] = []  # slot -> edge key, None once dead
        self._pending: list[tuple[int, np.ndarray]] = []
        self._dead = 0

    def set(self, key: tuple[int, int], cells: np.ndarray) -> None:
        self.remove(key)
        slot = len(self._key_of)
        self._key_of.append(key)
        self._slot_of[key] = slot
        if len(cells):
            self._pending.append((slot, np.asarray(cells, dtype=np.int64)))

    def remove(self, key: tuple[int, int]) -> None:
        slot = self._slot_of.pop(key, None)
        if slot is not None:
            self._key_of[slot] = None
            self._dead += 1

    def invalid(self, flat_safe: np.ndarray) -> list[tuple[int, int]]:
        """Keys of the edges with a cell that is not safe in `flat_safe`."""
        if self._pending:
            slots = np.array([s for s, _ in self._pending], dtype=np.int64)
            lens = [len(c) for _, c in self._pending]
            self._cells = np.concatenate([self._cells, *(c for _, c in self._pending)])
            self._owner = np.concatenate([self._owner, np.repeat(slots, lens)])
            self._pending = []
        if self._dead > max(len(self._key_of) // 2, 64):
            alive = np.array([k is not None for k in self._key_of])
            renumber = np.cumsum(alive) - 1
            keep = alive[self._owner]
            self._cells, self._owner = self._cells[keep], renumber[self._owner[keep]]
            self._key_of = [k for k in self._key_of if k is not None]
            self._slot_of = {k: i for i, k in enumerate(self._key_of)}
            self._dead = 0
        bad = unique_ints(self._owner[~flat_safe[self._cells]]).tolist()
        return [k for k in (self._key_of[s] for s in bad) if k is not None]


_SQ2M1 = np.sqrt(2.0) - 1.0
_SQ3MSQ2 = np.sqrt(3.0) - np.sqrt(2.0)


def _octile(d: np.ndarray) -> np.ndarray:
    """3-D octile distance (cells) for integer offsets d (..., 3): the 26-connected free-grid metric.

    With |d| sorted a >= b >= c: sqrt3 c + sqrt2 (b - c) + (a - b) = a + (sqrt2-1) b + (sqrt3-sqrt2) c.
    """
    s = np.sort(np.abs(d), axis=-1)
    return s[..., 2] + _SQ2M1 * s[..., 1] + _SQ3MSQ2 * s[..., 0]


class GridAStar:
    """26-connected A* over a padded boolean grid, with an octile heuristic and an expansion bound.

    `passable` is the padded (nx+2, ny+2, nz+2) bool array (border False); it is read live, so the
    owner can update it in place. Scratch arrays (g, closed, parent) persist between searches and
    only touched entries are reset, so small searches cost only what they expand.
    """

    def __init__(
        self,
        passable: np.ndarray,
        resolution: float,
        heuristic_weight: float = 1.0,
        use_compiled: bool = True,
    ):
        assert passable.ndim == 3, passable.shape
        self.passable = passable
        self.flat = passable.reshape(-1)  # view
        self.res = float(resolution)
        self.w = float(heuristic_weight)
        self.shape = passable.shape
        sx, sy = self.shape[1] * self.shape[2], self.shape[2]
        self.strides = np.array([sx, sy, 1], dtype=np.int64)
        d = np.array([o for o in product((-1, 0, 1), repeat=3) if o != (0, 0, 0)], dtype=np.int64)
        self.offsets = d @ self.strides  # (26,) flat offsets
        self.doff = d.astype(np.int32)  # (26, 3) coordinate steps of the offsets
        self.step_cost = self.res * np.linalg.norm(d, axis=1)  # (26,) m
        n = self.flat.size
        self.g = np.full(n, np.inf)
        self.closed = np.zeros(n, dtype=bool)
        self.parent = np.zeros(n, dtype=np.int64)
        # per-cell padded coordinates (heuristic and box tests without divmod per expansion)
        ii = np.indices(self.shape, dtype=np.int32).reshape(3, -1)
        self.cx, self.cy, self.cz = ii[0], ii[1], ii[2]
        self.expansions = 0  # of the last search
        self.compiled = use_compiled and numba_available()
        self._touched = np.empty(0, dtype=np.int64)

    def _search_compiled(self, start, goal, max_expansions, box, weight, f_limit):
        """GridAStar.search through the numba kernel (same result, ~50x faster)."""
        flat = self.flat
        wr = (self.w if weight is None else float(weight)) * self.res
        need = min(flat.size, 26 * (int(max_expansions) + 2))
        if self._touched.size < need:
            self._touched = np.empty(need, dtype=np.int64)
        use_box = box is not None
        lo = np.asarray(box[0], dtype=np.int32) if use_box else np.zeros(3, dtype=np.int32)
        hi = np.asarray(box[1], dtype=np.int32) if use_box else np.zeros(3, dtype=np.int32)
        saved = (bool(flat[start]), bool(flat[goal]))
        flat[start] = flat[goal] = True
        nt = 0
        try:
            found, n_exp, nt = kernel_module("astar").astar(
                flat, self.g, self.closed, self.parent, self.cx, self.cy, self.cz,
                self.offsets, self.step_cost, int(start), int(goal), int(max_expansions),
                use_box, lo, hi, wr, _SQ2M1, _SQ3MSQ2, self._touched,
                self.doff, float(f_limit),
            )  # fmt: skip
            self.expansions = int(n_exp)
            if not found:
                return None
            length = float(self.g[goal])
            cells = [int(goal)]
            parent = self.parent
            while cells[-1] != start:
                cells.append(int(parent[cells[-1]]))
            return np.array(cells[::-1], dtype=np.int64), length
        finally:
            t = self._touched[:nt]
            self.g[t] = np.inf
            self.closed[t] = False
            flat[start], flat[goal] = saved

    def unravel(self, f) -> np.ndarray:
        """Padded flat index/indices -> (..., 3) padded grid coordinates."""
        f = np.asarray(f, dtype=np.int64)
        sx, sy = self.strides[0], self.strides[1]
        return np.stack([f // sx, (f % sx) // sy, f % sy], axis=-1)

    def search(
        self,
        start: int,
        goal: int,
        max_expansions: int,
        box: tuple[np.ndarray, np.ndarray] | None = None,
        weight: float | None = None,
        f_limit: float = np.inf,
    ) -> tuple[np.ndarray, float] | None:
        """Shortest 26-connected path between padded flat cells (both treated as passable).

        box: optional (lo, hi) inclusive padded-coordinate bounds the search may not leave.
        weight: heuristic weight for this search (default: the constructor's); w > 1 gives a
        path at most w times the optimum with far fewer expansions.
        f_limit: m; cells with g + h above it are never queued, so a search for a path that
        must beat a known route (length f_limit) gives up as soon as none can.
        Returns (cells (K,) padded flat from start to goal, length m) or None when the goal is not
        reached within max_expansions. The heuristic is consistent, so a closed cell's g is final
        and `ng < g[nb]` alone filters neighbours (heuristic_weight > 1 only breaks ties).
        """
        if self.compiled:
            return self._search_compiled(start, goal, max_expansions, box, weight, f_limit)
        flat, g, closed, parent = self.flat, self.g, self.closed, self.parent
        cx, cy, cz = self.cx, self.cy, self.cz
        gx, gy, gz = int(cx[goal]), int(cy[goal]), int(cz[goal])
        wr = (self.w if weight is None else float(weight)) * self.res
        saved = (bool(flat[start]), bool(flat[goal]))
        flat[start] = flat[goal] = True
        touched = [np.array([start], dtype=np.int64)]
        g[start] = 0.0
        parent[start] = -1
        h0 = wr * float(_octile(np.array([cx[start] - gx, cy[start] - gy, cz[start] - gz])))
        heap: list[tuple[float, int]] = [(h0, start)]
        found = False
        n_exp = 0
        lo = hi = None
        if box is not None:
            lo, hi = np.asarray(box[0]), np.asarray(box[1])
        offsets, step_cost = self.offsets, self.step_cost
        push, pop = heapq.heappush, heapq.heappop
        try:
            while heap:
                _, cur = pop(heap)
                if closed[cur]:
                    continue
                closed[cur] = True
                if cur == goal:
                    found = True
                    break
                n_exp += 1
                if n_exp > max_expansions:
                    break
                nb = cur + offsets
                ng = g[cur] + step_cost
                ok = flat[nb] & (ng < g[nb])
                nb = nb[ok]
                if nb.size == 0:
                    continue
                ng = ng[ok]
                x, y, z = cx[nb], cy[nb], cz[nb]
                if lo is not None:
                    inside = (
                        (x >= lo[0])
                        & (x <= hi[0])
                        & (y >= lo[1])
                        & (y <= hi[1])
                        & (z >= lo[2])
                        & (z <= hi[2])
                    )
                    if not inside.all():
                        nb, ng, x, y, z = nb[inside], ng[inside], x[inside], y[inside], z[inside]
                        if nb.size == 0:
                            continue
                dx, dy, dz = np.abs(x - gx), np.abs(y - gy), np.abs(z - gz)
                mx = np.maximum(np.maximum(dx, dy), dz)
                mn = np.minimum(np.minimum(dx, dy), dz)
                md = dx + dy + dz - mx - mn
                f = ng + wr * (mx + _SQ2M1 * md + _SQ3MSQ2 * mn)
                if f_limit < np.inf:
                    keep = f <= f_limit
                    if not keep.all():
                        nb, ng, f = nb[keep], ng[keep], f[keep]
                        if nb.size == 0:
                            continue
                g[nb] = ng
                parent[nb] = cur
                touched.append(nb)
                for fi, ni in zip(f.tolist(), nb.tolist()):
                    push(heap, (fi, ni))
            self.expansions = n_exp
            if not found:
                return None
            length = float(g[goal])
            cells = [goal]
            while cells[-1] != start:
                cells.append(int(parent[cells[-1]]))
            return np.array(cells[::-1], dtype=np.int64), length
        finally:
            t = np.concatenate(touched)
            g[t] = np.inf
            closed[t] = False
            flat[start], flat[goal] = saved


def path_length(path: np.ndarray | None) -> float:
    """Length (m) of a (K, 3) polyline; inf for None."""
    if path is None:
        return float("inf")
    path = np.asarray(path, dtype=float)
    if len(path) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


class NavigationGraph:
    """EPIC-style region graph over the measured map, kept current by `update`.

    Node ids: region nodes use the region's flat index; history nodes count up from the number of
    regions. Call `update(voxel_map, changed)` after each map integration (changed=None rebuilds),
    `add_history(p)` with the vehicle position, then `path` / `costs_from` for planning.

    `fast_paths` (class default True when numba imports; settable per instance) selects the
    compiled segment checks, per-point attachment caching between map/graph changes and the
    direct region-cell listing; False is the reference implementation (same results).
    """

    fast_paths: bool = numba_available()

    def __init__(self, config: GraphConfig | None = None):
        self.config = config if config is not None else GraphConfig()
        self._shape: tuple[int, int, int] | None = None
        self._pos: dict[int, np.ndarray] = {}  # node id -> (3,) world position
        self._score: dict[int, float] = {}  # region node id -> occupied distance at selection, m
        self._edges: dict[tuple[int, int], _Edge] = {}
        self._edge_cells = _EdgeCellIndex()  # the edges' cells, for revalidation
        self._adj: dict[int, set[int]] = {}
        self._history: list[int] = []
        self._pending_history: list[np.ndarray] = []
        self._travel = 0.0  # m travelled since the last history node
        self._focus: np.ndarray | None = None  # latest vehicle position: edge searches start here
        self._deferred: set[tuple[int, int]] = set()  # pairs waiting for an edge search
        # pair -> (padded end cells a, b, region range, update count) of a region-bounded
        # search that found no path: the same search in an unchanged box fails again, so it
        # is skipped (_known_to_fail); _safe_stamp[region] = update count of its last
        # safe-mask change
        self._failed: dict[tuple[int, int], tuple[int, int, tuple, int]] = {}
        self._update_count = 0
        self._csr_cache = None
        # point bytes -> attachments; valid while the node set and the safe mask are unchanged
        self._att_cache: dict[bytes, list[tuple[int, float, np.ndarray]]] = {}
        self._adj_cache: tuple = (None,)  # (_csr() tuple it was built from, indptr, indices, w)

    # ------------------------------------------------------------------ map state
    def _setup(self, vm) -> None:
        """Allocate the safe mask and the region tiling for the map's grid."""
        cfg = self.config
        self._shape = tuple(int(s) for s in vm.state.shape)
        self._origin = np.asarray(vm.origin, dtype=float).copy()
        self._res = float(vm.resolution)
        nx, ny, nz = self._shape
        self._safe_pad = np.zeros((nx + 2, ny + 2, nz + 2), dtype=bool)
        self._safe = self._safe_pad[1:-1, 1:-1, 1:-1]  # view into the padded mask
        self._occ = np.zeros(self._shape, dtype=np.float32)
        self._astar = GridAStar(self._safe_pad, self._res, cfg.heuristic_weight)
        self._bfs_seen = np.zeros(self._safe_pad.size, dtype=bool)  # flood-fill scratch
        self._bfs_queue = np.empty(0, dtype=np.int64)
        rs = np.asarray(cfg.region_size, dtype=float)
        # region of each cell along each axis, by cell centre
        self._reg_axis = [
            np.floor((np.arange(n) + 0.5) * self._res / rs[a]).astype(np.int64)
            for a, n in enumerate(self._shape)
        ]
        self._nreg = np.array([r[-1] + 1 for r in self._reg_axis], dtype=np.int64)
        self._nreg_total = int(np.prod(self._nreg))
        # cell ranges [lo, hi) of each region along each axis
        self._reg_lo = [
            np.searchsorted(r, np.arange(m)) for r, m in zip(self._reg_axis, self._nreg)
        ]
        self._reg_hi = [
            np.searchsorted(r, np.arange(m), side="right")
            for r, m in zip(self._reg_axis, self._nreg)
        ]
        rc = np.stack(np.unravel_index(np.arange(self._nreg_total), tuple(self._nreg)), axis=1)
        d = np.array([o for o in product((-1, 0, 1), repeat=3) if o != (0, 0, 0)])
        if not cfg.connect_z_diagonals:
            d = d[(d[:, 2] == 0) | np.all(d[:, :2] == 0, axis=1)]
        q = rc[:, None, :] + d[None]  # (R, D, 3)
        ok = np.all((q >= 0) & (q < self._nreg), axis=2)
        qf = np.ravel_multi_index(
            tuple(np.clip(q, 0, self._nreg - 1).reshape(-1, 3).T), tuple(self._nreg)
        )
        qf = qf.reshape(-1, len(d))
        self._reg_nbrs = [qf[r][ok[r]].tolist() for r in range(self._nreg_total)]
        self._safe_stamp = np.zeros(tuple(self._nreg), dtype=np.int64)
        self._failed = {}
        self._pos.clear()
        self._score.clear()
        self._edges.clear()
        self._edge_cells.clear()
        self._adj.clear()
        self._history.clear()
        self._deferred = set()
        self._csr_cache = None
        self._att_cache = {}

    def _region_block(self, r: int) -> tuple[slice, slice, slice]:
        ri = np.unravel_index(r, tuple(self._nreg))
        return tuple(
            slice(int(self._reg_lo[a][ri[a]]), int(self._reg_hi[a][ri[a]])) for a in range(3)
        )

    def _refresh_block(self, vm, sl: tuple[slice, slice, slice]) -> None:
        """Recompute occupied distance and safety for the cells of one grid block."""
        idx = np.stack(
            np.meshgrid(*[np.arange(s.start, s.stop) for s in sl], indexing="ij"), axis=-1
        ).reshape(-1, 3)
        centres = self._origin + (idx + 0.5) * self._res
        occ = np.asarray(vm.occupied_distance(centres), dtype=np.float32).reshape(
            tuple(s.stop - s.start for s in sl)
        )
        self._occ[sl] = occ
        self._safe[sl] = (vm.state[sl] == FREE) & (occ >= self.config.safety_margin)

    def _refresh_all(self, vm) -> None:
        nx, ny, nz = self._shape
        for i0 in range(0, nx, 64):  # chunk along x to bound memory
            self._refresh_block(vm, (slice(i0, min(nx, i0 + 64)), slice(0, ny), slice(0, nz)))

    def _refresh_regions(self, vm, regions: np.ndarray) -> None:
        """Recompute occupied distance and safety for all cells of the given regions at once."""
        if len(regions) == 0:
            return
        if self.fast_paths:
            # the regions' cell blocks directly (no full-grid mask): flat and padded-flat
            # indices of every cell, region after region, in one compiled loop
            rc = np.unravel_index(np.asarray(regions, dtype=np.int64), tuple(self._nreg))
            lo = np.stack([self._reg_lo[a][rc[a]] for a in range(3)], axis=1).astype(np.int64)
            hi = np.stack([self._reg_hi[a][rc[a]] for a in range(3)], axis=1).astype(np.int64)
            n = int(np.prod(hi - lo, axis=1).sum())
            cells = np.empty(n, dtype=np.int64)
            pcells = np.empty(n, dtype=np.int64)
            _, sy, sz = self._shape
            kernel_module("map").region_cells(lo, hi, sy, sz, self._astar.strides, cells, pcells)
            if isinstance(vm, VoxelMap):
                # the cells' own distances (a cell centre maps back onto its cell exactly, so
                # this is occupied_distance(centres) without the world round trip)
                occ = vm._distance_at(cells).astype(np.float32)
            else:
                idx = np.stack(np.unravel_index(cells, self._shape), axis=1)
                occ = np.asarray(
                    vm.occupied_distance(self._origin + (idx + 0.5) * self._res), np.float32
                )
            self._occ.reshape(-1)[cells] = occ
            safe = (vm.state.reshape(-1)[cells] == FREE) & (occ >= self.config.safety_margin)
            flip = np.flatnonzero(self._safe_pad.reshape(-1)[pcells] != safe)
            if len(flip):  # cells are listed region after region
                ends = np.cumsum(np.prod(hi - lo, axis=1))
                self._stamp_regions(regions[np.searchsorted(ends, flip, side="right")])
            self._safe_pad.reshape(-1)[pcells] = safe
            return
        mark = np.zeros(self._nreg_total, dtype=bool)
        mark[regions] = True
        mark = mark.reshape(tuple(self._nreg))
        rx, ry, rz = self._reg_axis
        cells = np.flatnonzero(mark[rx[:, None, None], ry[None, :, None], rz[None, None, :]])
        idx = np.stack(np.unravel_index(cells, self._shape), axis=1)
        occ = np.asarray(vm.occupied_distance(self._origin + (idx + 0.5) * self._res), np.float32)
        self._occ.reshape(-1)[cells] = occ
        safe = (vm.state.reshape(-1)[cells] == FREE) & (occ >= self.config.safety_margin)
        flip = self._safe[tuple(idx.T)] != safe
        if flip.any():
            reg = np.stack([self._reg_axis[a][idx[flip, a]] for a in range(3)])
            self._stamp_regions(np.ravel_multi_index(tuple(reg), tuple(self._nreg)))
        self._safe[tuple(idx.T)] = safe

    def _stamp_regions(self, regions: np.ndarray) -> None:
        """Mark regions (flat ids) whose safe mask changed in this update."""
        self._safe_stamp.reshape(-1)[regions] = self._update_count

    def _pick_node(self, r: int) -> tuple[np.ndarray, float] | None:
        """Safest cell of region r: max occupied distance (capped at 3 m), ties -> nearest the centre."""
        sl = self._region_block(r)
        safe = self._safe[sl]
        if not safe.any():
            return None
        occ = np.minimum(self._occ[sl], 3.0)
        loc = np.stack(np.nonzero(safe), axis=1)
        base = np.array([s.start for s in sl])
        centre = (np.array([s.stop - s.start for s in sl]) - 1) / 2.0
        score = occ[safe] - 1e-3 * np.linalg.norm(loc - centre, axis=1)
        k = int(np.argmax(score))
        cell = loc[k] + base
        return self._origin + (cell + 0.5) * self._res, float(occ[tuple(loc[k])])

    def _pick_nodes(self, regions: np.ndarray) -> list[tuple[np.ndarray, float] | None]:
        """_pick_node for many regions through one compiled call (same picks)."""
        regions = np.asarray(regions, dtype=np.int64)
        if len(regions) == 0:
            return []
        rc = np.unravel_index(regions, tuple(self._nreg))
        lo = np.stack([self._reg_lo[a][rc[a]] for a in range(3)], axis=1).astype(np.int64)
        hi = np.stack([self._reg_hi[a][rc[a]] for a in range(3)], axis=1).astype(np.int64)
        cell = np.empty((len(regions), 3), dtype=np.int64)
        score = np.zeros(len(regions))
        kernel_module("map").pick_nodes(self._safe_pad, self._occ, lo, hi, cell, score)
        pos = self._origin + (cell + 0.5) * self._res
        return [None if cell[k, 0] < 0 else (pos[k], float(score[k])) for k in range(len(regions))]

    # ------------------------------------------------------------------ geometry helpers
    def _cell_of(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, 3) unpadded cell indices (may be out of bounds)."""
        return np.floor((np.atleast_2d(p) - self._origin) / self._res).astype(np.int64)

    def _pad_flat(self, idx: np.ndarray) -> np.ndarray:
        """(N, 3) unpadded indices -> padded flat indices; out-of-grid maps onto the blocked border."""
        hi = np.array(self._shape, dtype=np.int64) + 1
        c = np.clip(np.atleast_2d(idx) + 1, 0, hi)
        return c @ self._astar.strides

    def _flat_to_world(self, f: np.ndarray) -> np.ndarray:
        return self._origin + (self._astar.unravel(f) - 1 + 0.5) * self._res

    def _region_of_point(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) points -> (N, 3) region coordinates (clipped into the tiling)."""
        c = np.clip(self._cell_of(p), 0, np.array(self._shape) - 1)
        return np.stack([self._reg_axis[a][c[:, a]] for a in range(3)], axis=1)

    def _segment_samples(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sample N segments every resolution/3: returns (N, S) padded flat cells and (N, S) valid."""
        a, b = np.atleast_2d(a), np.atleast_2d(b)
        length = np.linalg.norm(b - a, axis=1)
        step = self._res / 3.0
        n = np.maximum(1, np.ceil(length / step).astype(np.int64))
        s_max = int(n.max()) + 1
        t = np.arange(s_max)[None, :] / n[:, None]
        valid = t <= 1.0 + 1e-12
        t = np.minimum(t, 1.0)
        pts = a[:, None, :] + t[..., None] * (b - a)[:, None, :]
        cells = self._pad_flat(self._cell_of(pts.reshape(-1, 3))).reshape(len(a), s_max)
        return cells, valid

    def segments_safe(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(N,) bool: segments a[i] -> b[i] (world, m) run through safe cells only."""
        a, b = np.atleast_2d(a), np.atleast_2d(b)
        if len(a) == 0:
            return np.zeros(0, dtype=bool)
        out = np.empty(len(a), dtype=bool)
        if self.fast_paths:
            kernel_module("map").segments_safe(
                self._safe_pad.reshape(-1),
                self._origin,
                self._res,
                np.asarray(self._shape, dtype=np.int64),
                self._astar.strides,
                np.ascontiguousarray(a, dtype=np.float64),
                np.ascontiguousarray(b, dtype=np.float64),
                out,
            )
            return out
        chunk = max(1, 400_000 // (int(np.linalg.norm(b - a, axis=1).max() / self._res * 3) + 2))
        for i in range(0, len(a), chunk):
            cells, valid = self._segment_samples(a[i : i + chunk], b[i : i + chunk])
            out[i : i + chunk] = np.all(self._safe_pad.reshape(-1)[cells] | ~valid, axis=1)
        return out

    def shortcut(self, path: np.ndarray) -> np.ndarray:
        """Greedy line-of-sight shortcutting: from each kept waypoint jump to the farthest safe one."""
        path = np.asarray(path, dtype=float)
        if len(path) <= 2:
            return path.copy()
        keep = [0]
        i = 0
        while i < len(path) - 1:
            js = np.arange(i + 1, len(path))
            ok = self.segments_safe(np.repeat(path[i][None], len(js), axis=0), path[js])
            ok[0] = True  # consecutive waypoints of a valid path are always joined
            i = int(js[np.nonzero(ok)[0].max()])
            keep.append(i)
        return path[keep]

    def _connected_in_box(self, fa: int, fb: int, box: tuple[np.ndarray, np.ndarray]) -> bool:
        """Cheap C-speed pre-check: are two padded cells in one safe component of the box?"""
        lo, hi = box
        if self.fast_paths:
            return self._connected_compiled(fa, fb, lo, hi)
        sub = self._safe_pad[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1, lo[2] : hi[2] + 1].copy()
        ca, cb = self._astar.unravel(fa) - lo, self._astar.unravel(fb) - lo
        if np.any(ca < 0) or np.any(cb < 0) or np.any(ca > hi - lo) or np.any(cb > hi - lo):
            return False
        sub[tuple(ca)] = sub[tuple(cb)] = True
        lab, _ = ndimage.label(sub, structure=np.ones((3, 3, 3), dtype=bool))
        return lab[tuple(ca)] != 0 and lab[tuple(ca)] == lab[tuple(cb)]

    def _connected_compiled(self, fa: int, fb: int, lo: np.ndarray, hi: np.ndarray) -> bool:
        """_connected_in_box by an early-exit compiled flood fill (same answer)."""
        st = self._astar
        lo = np.asarray(lo, dtype=np.int32)
        hi = np.asarray(hi, dtype=np.int32)
        n = int(hi[0] - lo[0] + 1) * int(hi[1] - lo[1] + 1) * int(hi[2] - lo[2] + 1)
        if self._bfs_queue.size < n:
            self._bfs_queue = np.empty(n, dtype=np.int64)
        flat = st.flat
        saved = (bool(flat[fa]), bool(flat[fb]))
        flat[fa] = flat[fb] = True
        try:
            return bool(
                kernel_module("astar").connected(
                    flat,
                    self._bfs_seen,
                    st.cx,
                    st.cy,
                    st.cz,
                    st.offsets,
                    int(fa),
                    int(fb),
                    lo,
                    hi,
                    self._bfs_queue,
                )  # fmt: skip
            )
        finally:
            flat[fa], flat[fb] = saved

    def _search_boxes(self, a: np.ndarray, b: np.ndarray) -> list[tuple]:
        """Search set-up of N segments (N, 3) -> (N, 3): per segment (padded flat cell of a,
        of b, padded-coordinate box (lo, hi) inclusive of their regions' blocks, and the
        region-coordinate range (rlo, rhi) it covers), computed for all segments at once."""
        fa = self._pad_flat(self._cell_of(a)).tolist()
        fb = self._pad_flat(self._cell_of(b)).tolist()
        ra, rb = self._region_of_point(a), self._region_of_point(b)
        rlo, rhi = np.minimum(ra, rb), np.maximum(ra, rb)
        lo = (np.stack([self._reg_lo[k][rlo[:, k]] for k in range(3)], axis=1) + 1).astype(np.int32)
        hi = np.stack([self._reg_hi[k][rhi[:, k]] for k in range(3)], axis=1).astype(np.int32)
        rlo, rhi = [tuple(r) for r in rlo.tolist()], [tuple(r) for r in rhi.tolist()]
        return [(fa[i], fb[i], (lo[i], hi[i]), (rlo[i], rhi[i])) for i in range(len(fa))]

    def _known_to_fail(self, key: tuple[int, int], ends: tuple) -> bool:
        """True when this pair's search already failed with the same `_search_boxes` entry and
        no region of the box has changed its safe mask since: the search would fail again (it
        reads only the safe mask inside the box)."""
        memo = self._failed.get(key)
        if memo is None or memo[0] != ends[0] or memo[1] != ends[1] or memo[2] != ends[3]:
            return False
        r0, r1 = ends[3]
        span = self._safe_stamp[r0[0] : r1[0] + 1, r0[1] : r1[1] + 1, r0[2] : r1[2] + 1]
        return int(span.max()) <= memo[3]

    def _local_astar(
        self,
        p: np.ndarray,
        q: np.ndarray,
        max_exp: int,
        ends: tuple,
        key: tuple[int, int] | None = None,
    ) -> tuple[np.ndarray, float, np.ndarray] | None:
        """Grid A* from p to q inside the blocks of their regions.

        Returns (polyline (K,3), length m, padded flat cells (K,)) or None. `ends` is the
        `_search_boxes` entry of (p, q); with a pair `key` a failure is remembered for
        `_known_to_fail`."""
        fa, fb, box, regions = ends
        res = None
        if self._connected_in_box(fa, fb, box):
            res = self._astar.search(
                fa, fb, max_exp, box=box, weight=self.config.edge_heuristic_weight
            )
        if res is None:
            if key is not None:
                self._failed[key] = (fa, fb, regions, self._update_count)
            return None
        if key is not None:
            self._failed.pop(key, None)
        return (*self._cells_polyline(res[0], p, q), res[0])

    def _cells_polyline(self, cells: np.ndarray, p: np.ndarray, q: np.ndarray):
        pts = self._flat_to_world(cells)
        pts[0], pts[-1] = p, q
        if len(pts) == 1:
            pts = np.stack([p, q])
        return pts, path_length(pts)

    # ------------------------------------------------------------------ edges
    def _set_edge(self, u: int, v: int, e: _Edge | None) -> None:
        key = (min(u, v), max(u, v))
        if e is None:
            if self._edges.pop(key, None) is not None:
                self._adj[u].discard(v)
                self._adj[v].discard(u)
                self._edge_cells.remove(key)
                self._csr_cache = None
            return
        self._edges[key] = e
        self._edge_cells.set(key, e.cells)
        self._adj.setdefault(u, set()).add(v)
        self._adj.setdefault(v, set()).add(u)
        self._csr_cache = None

    def _remove_node(self, u: int) -> None:
        self._att_cache = {}
        for v in list(self._adj.get(u, ())):
            self._set_edge(u, v, None)
        self._adj.pop(u, None)
        self._pos.pop(u, None)
        self._score.pop(u, None)

    def _connect_pairs(self, pairs: list[tuple[int, int]], budget: int | None = None) -> None:
        """(Re)compute edges for node pairs: straight segment if safe, else region-bounded A*.

        Pairs are processed in the given order; once `budget` A* searches ran, the remaining
        non-straight pairs are deferred to the next update (their edges stay absent meanwhile).
        """
        if not pairs:
            return
        a = np.stack([self._pos[min(u, v)] for u, v in pairs])
        b = np.stack([self._pos[max(u, v)] for u, v in pairs])
        flat_safe = self._safe_pad.reshape(-1)
        cfg = self.config
        searches = 0
        chunk = 2000
        for i0 in range(0, len(pairs), chunk):
            cells, valid = self._segment_samples(a[i0 : i0 + chunk], b[i0 : i0 + chunk])
            straight = np.all(flat_safe[cells] | ~valid, axis=1)
            bent = np.flatnonzero(~straight)
            boxes = dict(zip(bent.tolist(), self._search_boxes(a[i0 + bent], b[i0 + bent])))
            for k in range(len(cells)):
                u, v = pairs[i0 + k]
                ak, bk = a[i0 + k], b[i0 + k]
                if straight[k]:
                    e = _Edge(
                        float(np.linalg.norm(bk - ak)), np.stack([ak, bk]), cells[k][valid[k]], True
                    )
                    self._set_edge(u, v, e)
                    continue
                key = (min(u, v), max(u, v))
                ends = boxes[k]
                if self._known_to_fail(key, ends):
                    e = None  # not counted against the budget: nothing is searched
                elif budget is not None and searches >= budget:
                    self._set_edge(u, v, None)
                    self._deferred.add(key)
                    continue
                else:
                    searches += 1
                    res = self._local_astar(ak, bk, cfg.edge_max_expansions, ends, key)
                    if res is None:
                        e = None
                    else:
                        # validated on the A* cells themselves: samples of a diagonal step can
                        # clip the corner of an unsafe cell the 26-connected search may pass
                        pts, length, cells_k = res
                        e = _Edge(length, pts, cells_k, False)
                self._set_edge(u, v, e)

    def _neighbour_regions(self, r: int) -> list[int]:
        """Flat ids of the (up to 26) regions adjacent to region r (precomputed table)."""
        return self._reg_nbrs[r]

    def _history_pairs(self, h: int, hist_pos: np.ndarray | None = None) -> list[tuple[int, int]]:
        """Candidate partners of history node h: its region's node, the 26 neighbours', other
        history nodes near it. hist_pos: `_history_positions()` when the caller has it."""
        rc = self._region_of_point(self._pos[h][None])[0]
        r = int(np.ravel_multi_index(tuple(rc), tuple(self._nreg)))
        partners = [q for q in [r, *self._neighbour_regions(r)] if q in self._pos]
        lim = self.config.history_spacing * 1.5
        if hist_pos is None:
            hist_pos = self._history_positions()
        dist = np.linalg.norm(hist_pos - self._pos[h], axis=1).tolist()
        partners += [q for q, d in zip(self._history, dist) if q != h and d <= lim]
        return [(h, q) for q in partners]

    def _history_positions(self) -> np.ndarray:
        """(H, 3) positions of the history nodes, in `_history` order."""
        return np.array([self._pos[h] for h in self._history]).reshape(-1, 3)

    def _dirty_regions(self, changed: np.ndarray) -> np.ndarray:
        """(D,) sorted region ids within safety_margin (+1 cell) of any changed flat cell."""
        if changed.size == 0:
            return np.zeros(0, dtype=np.int64)
        idx = np.stack(np.unravel_index(changed, self._shape), axis=1)
        m = int(np.ceil(self.config.safety_margin / self._res)) + 1
        hi_idx = np.array(self._shape) - 1
        lo = [self._reg_axis[a][np.clip(idx[:, a] - m, 0, hi_idx[a])] for a in range(3)]
        hi = [self._reg_axis[a][np.clip(idx[:, a] + m, 0, hi_idx[a])] for a in range(3)]
        mark = np.zeros(tuple(self._nreg), dtype=bool)
        spans = [int((hi[a] - lo[a]).max()) + 1 for a in range(3)]
        for k in product(*[range(s) for s in spans]):  # usually 2 x 2 x 2 region offsets
            mark[tuple(np.minimum(lo[a] + k[a], hi[a]) for a in range(3))] = True
        return np.flatnonzero(mark)

    # ------------------------------------------------------------------ public API
    def update(self, voxel_map, changed_flat_indices: np.ndarray | None = None) -> None:
        """Bring the graph up to date with the map.

        changed_flat_indices: (K,) flat indices into voxel_map.state whose state changed (from
        `VoxelMap.integrate`); None (or a new grid) rebuilds everything. Regions within the safety
        margin of a changed cell are re-evaluated: safety mask, node choice (with hysteresis), and
        the edges of those nodes; every other edge is revalidated against the new safety mask.
        """
        cfg = self.config
        self._att_cache = {}  # safe mask and nodes may change below
        self._update_count += 1
        full = (
            self._shape is None
            or _grid_shape(voxel_map) != self._shape
            or changed_flat_indices is None
        )
        if full:
            kept = [self._pos[h] for h in self._history if h in self._pos]
            self._setup(voxel_map)
            self._pending_history = kept + self._pending_history  # history survives a rebuild
            self._refresh_all(voxel_map)
            dirty = np.arange(self._nreg_total)
        else:
            ch = np.asarray(changed_flat_indices, dtype=np.int64).reshape(-1)
            if ch.size == 0 and not self._pending_history and not self._deferred:
                return
            dirty = self._dirty_regions(ch)
            self._refresh_regions(voxel_map, dirty)

        moved: set[int] = set()
        picks = self._pick_nodes(dirty) if self.fast_paths else None
        if self.fast_paths and not full:
            # the old nodes' safety, all at once (the loop below only touches region r itself)
            had = [r for r in dirty.tolist() if r in self._pos]
            pts = np.array([self._pos[r] for r in had]).reshape(-1, 3)
            safe_old = dict(zip(had, self.is_safe(pts).tolist())) if had else {}
        for n_r, r in enumerate(dirty.tolist()):
            pick = self._pick_node(r) if picks is None else picks[n_r]
            if pick is None:
                if r in self._pos:
                    self._remove_node(r)
                continue
            pos, score = pick
            if r in self._pos and not full:
                old = self._pos[r]
                if self.fast_paths:
                    still_safe = bool(safe_old[r])
                else:
                    still_safe = bool(self.is_safe(old[None])[0])
                if still_safe and score <= self._score[r] + cfg.node_hysteresis:
                    continue
                self._remove_node(r)
            self._pos[r] = pos
            self._score[r] = score
            self._adj.setdefault(r, set())
            moved.add(r)

        # revalidate edges against the new mask
        flat_safe = self._safe_pad.reshape(-1)
        invalid = self._edge_cells.invalid(flat_safe)  # one gather over all edges' cells
        for u, v in invalid:
            self._set_edge(u, v, None)
        # history nodes whose own cell became unsafe are dropped
        hist_pos = self._history_positions()
        keep = flat_safe[self._pad_flat(self._cell_of(hist_pos))] if self._history else []
        if not np.all(keep):
            for h in [h for h, ok in zip(self._history, keep.tolist()) if not ok]:
                self._remove_node(h)
                self._history.remove(h)
            hist_pos = hist_pos[keep]

        dirty_set = set(dirty.tolist())
        pairs: set[tuple[int, int]] = set(invalid)
        for r in dirty_set:
            if r not in self._pos:
                continue
            for q in self._neighbour_regions(r):
                if q not in self._pos:
                    continue
                key = (min(r, q), max(r, q))
                e = self._edges.get(key)
                if r in moved or q in moved or e is None:
                    pairs.add(key)
        hist_regions = (
            np.ravel_multi_index(tuple(self._region_of_point(hist_pos).T), tuple(self._nreg))
            if self._history
            else np.zeros(0, dtype=np.int64)
        )
        for h, region in zip(self._history, hist_regions.tolist()):
            if (
                region in dirty_set
                or any(q in moved for q in self._adj.get(h, ()))
                or not self._adj.get(h)
            ):
                pairs.update((min(a, b), max(a, b)) for a, b in self._history_pairs(h, hist_pos))
        pairs |= self._deferred
        self._deferred = set()
        pairs = sorted(p for p in pairs if p[0] in self._pos and p[1] in self._pos)
        if self._focus is not None and pairs:
            mid = np.stack([self._pos[u] + self._pos[v] for u, v in pairs]) / 2.0
            order = np.argsort(np.linalg.norm(mid - self._focus, axis=1), kind="stable")
            pairs = [pairs[i] for i in order]
        self._connect_pairs(pairs, budget=cfg.max_edge_searches)
        self._connect_pending()

    def add_history(self, position: np.ndarray) -> bool:
        """Record the vehicle position (3,); adds a history node at the first call and then after
        every history_spacing m of travel (summed between consecutive calls).

        Returns True when a node was (or will be, at the next update) added. Connection needs the
        map, so before the first `update` the node waits.
        """
        p = np.asarray(position, dtype=float).reshape(3)
        first = self._focus is None
        if not first:
            self._travel += float(np.linalg.norm(p - self._focus))
        self._focus = p.copy()
        if not first and self._travel < self.config.history_spacing - 1e-9:
            return False
        self._travel = 0.0
        self._pending_history.append(p.copy())
        if self._shape is not None:
            self._connect_pending()
        return True

    def _connect_pending(self) -> None:
        if self._shape is None:
            return
        while self._pending_history:
            p = self._pending_history.pop(0)
            c = self._pad_flat(self._cell_of(p[None]))[0]
            if not self._safe_pad.reshape(-1)[c]:
                continue  # the drone was inside the margin; a history node there would be unsafe
            h = self._nreg_total + (
                max(self._history) - self._nreg_total + 1 if self._history else 0
            )
            self._pos[h] = p
            self._att_cache = {}
            self._adj.setdefault(h, set())
            self._history.append(h)
            self._connect_pairs(sorted({(min(a, b), max(a, b)) for a, b in self._history_pairs(h)}))

    # ------------------------------------------------------------------ queries
    @property
    def nodes(self) -> dict[int, np.ndarray]:
        """Node id -> (3,) world position (copy)."""
        return {k: v.copy() for k, v in self._pos.items()}

    @property
    def history_nodes(self) -> list[int]:
        return list(self._history)

    def edges(self) -> dict[tuple[int, int], float]:
        """(u, v) with u < v -> edge length (m)."""
        return {k: e.cost for k, e in self._edges.items()}

    def edge_points(self, u: int, v: int) -> np.ndarray | None:
        """(K, 3) polyline of the edge from u to v, or None when there is no edge."""
        e = self._edges.get((min(u, v), max(u, v)))
        if e is None:
            return None
        return e.points.copy() if u < v else e.points[::-1].copy()

    def is_safe(self, p: np.ndarray) -> np.ndarray:
        """(N,) bool: the points' cells are safe (free, >= safety_margin from occupied)."""
        return self._safe_pad.reshape(-1)[self._pad_flat(self._cell_of(p))]

    def _csr(self):
        if self._csr_cache is None:
            ids = sorted(self._pos)
            keys = np.array(list(self._edges), dtype=np.int64).reshape(-1, 2)
            sorted_ids = np.array(ids, dtype=np.int64)
            u = np.searchsorted(sorted_ids, keys[:, 0])
            v = np.searchsorted(sorted_ids, keys[:, 1])
            cost = np.fromiter((e.cost for e in self._edges.values()), float, len(self._edges))
            w = np.maximum(cost, 1e-9)
            pos = np.stack([self._pos[n] for n in ids]) if ids else np.zeros((0, 3))
            self._csr_cache = (ids, u, v, w, pos)
        return self._csr_cache

    def _adjacency(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Symmetric CSR (indptr, indices, weights) of the `_csr()` graph, cached with it."""
        csr = self._csr()
        if self._adj_cache[0] is not csr:
            ids, u, v, w, _ = csr
            m = len(ids)
            rows = np.concatenate([u, v])
            order = np.argsort(rows, kind="stable")
            indices = np.concatenate([v, u])[order]
            weights = np.concatenate([w, w])[order]
            indptr = np.zeros(m + 1, dtype=np.int64)
            np.cumsum(np.bincount(rows, minlength=m), out=indptr[1:])
            self._adj_cache = (csr, indptr, indices.astype(np.int64), weights)
        return self._adj_cache[1:]

    def _escape(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray | None] | None:
        """Move p onto a safe cell: (safe point, hop polyline or None) or None if none within escape_radius."""
        c = self._cell_of(p[None])[0]
        if self.is_safe(p[None])[0]:
            return p, None
        r = int(np.ceil(self.config.escape_radius / self._res))
        lo = np.maximum(c - r, 0)
        hi = np.minimum(c + r + 1, np.array(self._shape))
        if np.any(hi <= lo):
            return None
        sub = self._safe[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
        loc = np.stack(np.nonzero(sub), axis=1)
        if len(loc) == 0:
            return None
        pts = self._origin + (loc + lo + 0.5) * self._res
        d = np.linalg.norm(pts - p, axis=1)
        k = int(np.argmin(d))
        if d[k] > self.config.escape_radius:
            return None
        return pts[k], np.stack([p, pts[k]])

    def _attach(
        self, pts: np.ndarray, ids_pos: np.ndarray
    ) -> list[list[tuple[int, float, np.ndarray]]]:
        """Attach safe points (N,3) to graph nodes: per point a list of (node idx, cost m, polyline point->node).

        ids_pos must be the current `_csr()` node positions. With fast_paths, results are cached
        per point until the node set or the safe mask changes (the lists are shared: read only).
        """
        if not self.fast_paths:
            return self._attach_points(pts, ids_pos)
        cache = self._att_cache
        keys = [p.tobytes() for p in pts]
        out = [cache.get(k) for k in keys]
        miss = [i for i, o in enumerate(out) if o is None]
        if miss:
            for i, att in zip(miss, self._attach_points(pts[miss], ids_pos)):
                cache[keys[i]] = out[i] = att
        return out

    def _attach_points(
        self, pts: np.ndarray, ids_pos: np.ndarray
    ) -> list[list[tuple[int, float, np.ndarray]]]:
        """_attach without the cache."""
        cfg = self.config
        out: list[list[tuple[int, float, np.ndarray]]] = [[] for _ in range(len(pts))]
        if len(ids_pos) == 0 or len(pts) == 0:
            return out
        d = np.linalg.norm(pts[:, None, :] - ids_pos[None, :, :], axis=2)  # (N, M)
        pi, nj = np.nonzero(d <= cfg.attach_radius)
        ok = self.segments_safe(pts[pi], ids_pos[nj]) if len(pi) else np.zeros(0, dtype=bool)
        if self.fast_paths:
            pi, nj = pi[ok], nj[ok]
            polys = np.stack([pts[pi], ids_pos[nj]], axis=1)  # (K, 2, 3): point -> node
            for k, (i, j, c) in enumerate(zip(pi.tolist(), nj.tolist(), d[pi, nj].tolist())):
                out[i].append((j, c, polys[k]))
        else:
            for i, j in zip(pi[ok].tolist(), nj[ok].tolist()):
                out[i].append((j, float(d[i, j]), np.stack([pts[i], ids_pos[j]])))
        for i in range(len(pts)):
            if out[i]:
                continue
            near = np.argsort(d[i])[: cfg.attach_k]
            near = near[d[i, near] <= cfg.attach_radius]
            boxes = self._search_boxes(np.repeat(pts[i][None], len(near), axis=0), ids_pos[near])
            for j, ends in zip(near.tolist(), boxes):
                res = self._local_astar(pts[i], ids_pos[j], cfg.attach_max_expansions, ends)
                if res is not None:
                    out[i].append((j, res[1], res[0]))
        return out

    def _grid_route(
        self,
        s: np.ndarray,
        g: np.ndarray,
        max_expansions: int,
        weight: float | None = None,
        shorter_than: float = np.inf,
    ) -> tuple[np.ndarray, float] | None:
        """Grid A* polyline s -> g and its length, or None. shorter_than: m, the search only
        looks for routes shorter than this (a polyline through cell centres is at least as long
        as its cell path, so cells that cannot beat it are pruned; the 1e-5 slack covers the
        heuristic weight's 1e-6)."""
        fa, fb = (int(x) for x in self._pad_flat(self._cell_of(np.stack([s, g]))))
        limit = shorter_than * (1.0 + 1e-5) if np.isfinite(shorter_than) else np.inf
        res = self._astar.search(fa, fb, max_expansions, weight=weight, f_limit=limit)
        if res is None:
            return None
        return self._cells_polyline(res[0], s, g)

    def _routes(
        self, start: np.ndarray, goals: np.ndarray, want_paths: bool, grid_search: bool = True
    ):
        """Shared core of `costs_from` and `path`: (costs (N,), polylines or None).
        grid_search=False leaves out the direct grid A* of close goals."""
        assert self._shape is not None, "call update(voxel_map) before planning"
        self._connect_pending()
        cfg = self.config
        start = np.asarray(start, dtype=float).reshape(3)
        goals = np.atleast_2d(np.asarray(goals, dtype=float))
        assert goals.shape[1] == 3, goals.shape
        n = len(goals)
        costs = np.full(n, np.inf)
        paths: list[np.ndarray | None] = [None] * n
        esc = self._escape(start)
        if esc is None:
            return costs, paths
        s, s_hop = esc
        s_pre = 0.0 if s_hop is None else path_length(s_hop)
        # goals: escape unsafe ones
        g_safe = goals.copy()
        g_hop: list[np.ndarray | None] = [None] * n
        usable = np.ones(n, dtype=bool)
        for i in np.nonzero(~self.is_safe(goals))[0].tolist():
            e = self._escape(goals[i])
            if e is None:
                usable[i] = False
            else:
                g_safe[i] = e[0]
                g_hop[i] = None if e[1] is None else e[1][::-1]
        g_post = np.array([0.0 if h is None else path_length(h) for h in g_hop])

        # direct straight segment
        direct = usable & self.segments_safe(np.repeat(s[None], n, axis=0), g_safe)
        costs[direct] = np.linalg.norm(g_safe[direct] - s, axis=1)
        choice: list[tuple] = [("direct",) if direct[i] else None for i in range(n)]

        # graph route
        ids, u, v, w, pos = self._csr()
        rest = np.nonzero(usable & ~direct)[0]
        if len(rest) and len(ids):
            s_att = self._attach(s[None], pos)[0]
            if s_att:
                m = len(ids)
                vu = np.full(len(s_att), m, dtype=np.int64)
                vv = np.array([a[0] for a in s_att], dtype=np.int64)
                vw = np.array([max(a[1], 1e-9) for a in s_att])
                if self.fast_paths and not want_paths:
                    # compiled Dijkstra on the cached adjacency (costs only; path() keeps
                    # scipy's predecessors so its polylines are bit-identical)
                    indptr, indices, weights = self._adjacency()
                    dist = np.empty(m)
                    pred = np.empty(m, dtype=np.int64)
                    kernel_module("map").dijkstra_seeded(
                        indptr, indices, weights, vv, vw, dist, pred
                    )
                else:
                    mat = coo_matrix(
                        (
                            np.concatenate([w, vw]),
                            (np.concatenate([u, vu]), np.concatenate([v, vv])),
                        ),
                        shape=(m + 1, m + 1),
                    ).tocsr()
                    dist, pred = dijkstra(mat, directed=False, indices=m, return_predecessors=True)
                g_att = self._attach(g_safe[rest], pos)
                for i, atts in zip(rest.tolist(), g_att):
                    best, bj, bpoly = np.inf, -1, None
                    for j, c, poly in atts:
                        if dist[j] + c < best:
                            best, bj, bpoly = dist[j] + c, j, poly
                    if best < costs[i]:
                        costs[i] = best
                        choice[i] = ("graph", bj, bpoly)
        # close goals: a direct grid A* (graph routes detour through region nodes)
        near = usable & ~direct & (np.linalg.norm(g_safe - s, axis=1) <= cfg.direct_distance)
        for i in np.nonzero(near)[0].tolist() if grid_search else []:
            res = self._grid_route(s, g_safe[i], cfg.direct_max_expansions, shorter_than=costs[i])
            if res is not None and res[1] < costs[i]:
                costs[i] = res[1]
                choice[i] = ("grid", res[0])
        costs += s_pre + g_post

        if want_paths:
            for i in range(n):
                ch = choice[i]
                if ch is None or not np.isfinite(costs[i]):
                    continue
                if ch[0] == "direct":
                    body = np.stack([s, g_safe[i]])
                elif ch[0] == "grid":
                    body = ch[1]
                else:
                    _, bj, bpoly = ch
                    chain = [bj]
                    while pred[chain[-1]] >= 0 and pred[chain[-1]] != len(ids):
                        chain.append(int(pred[chain[-1]]))
                    chain = chain[::-1]  # start-attached node ... bj
                    first = next(a for a in s_att if a[0] == chain[0])
                    parts = [first[2]]
                    for a, b in zip(chain[:-1], chain[1:]):
                        parts.append(self.edge_points(ids[a], ids[b]))
                    parts.append(bpoly[::-1])
                    body = np.concatenate([parts[0]] + [p[1:] for p in parts[1:]])
                segs = (
                    ([s_hop] if s_hop is not None else [])
                    + [body]
                    + ([g_hop[i]] if g_hop[i] is not None else [])
                )
                full = np.concatenate([segs[0]] + [p[1:] for p in segs[1:]])
                paths[i] = full
        return costs, paths

    def costs_from(
        self, voxel_map, start: np.ndarray, goals: np.ndarray, grid_search: bool = True
    ) -> np.ndarray:
        """(N,) path lengths (m) from start (3,) to goals (N, 3); inf where unreachable.

        One Dijkstra over the graph serves all goals. Equals `path_length(path(..., shortcut=False))`.
        The map must already be integrated with `update`; voxel_map is taken for symmetry and
        to rebuild when its grid changed. grid_search=False skips the direct grid A* of close
        goals (straight segment or graph route only, as EPIC's graph costs): for the
        viewpoint-to-viewpoint costs, where 41 % of those searches used up their expansion
        bound and 89 % found nothing shorter (kth, 90 s), ~8 s of every 90 s of mission.
        """
        self._ensure(voxel_map)
        return self._routes(start, goals, want_paths=False, grid_search=grid_search)[0]

    def path(
        self, voxel_map, start: np.ndarray, goal: np.ndarray, shortcut: bool = True
    ) -> np.ndarray | None:
        """(K, 3) safe polyline from start to goal (world, m; first = start, last = goal) or None.

        The cheapest of: the straight segment, the graph route (start/goal attached to nearby
        nodes), a direct grid A* for goals within direct_distance. A start or goal inside the
        safety margin first hops to the nearest safe cell within escape_radius. shortcut=False
        returns the raw route whose length `costs_from` reports; True shortcuts it by line of sight.
        """
        self._ensure(voxel_map)
        _, paths = self._routes(start, np.asarray(goal, dtype=float)[None], want_paths=True)
        p = paths[0]
        if p is None:
            return None
        return self.shortcut(p) if shortcut else p

    def grid_path(
        self, voxel_map, start: np.ndarray, goal: np.ndarray, weight: float | None = None
    ) -> np.ndarray | None:
        """Plain grid A* start -> goal (no graph), bounded by max_expansions; (K, 3) polyline of
        cell centres between the exact start and goal, or None. Start/goal cells count as free.
        weight: heuristic weight (default heuristic_weight, near-optimal; 1.5 is much faster in
        cluttered maps for a path at most 1.5x longer)."""
        self._ensure(voxel_map)
        res = self._grid_route(
            np.asarray(start, float), np.asarray(goal, float), self.config.max_expansions, weight
        )
        return None if res is None else res[0]

    def _ensure(self, voxel_map) -> None:
        if self._shape is None or tuple(_grid_shape(voxel_map)) != self._shape:
            self.update(voxel_map, None)


def _grid_shape(voxel_map) -> tuple[int, int, int]:
    """Grid shape of a measured map (the contract's `state` array)."""
    return tuple(int(s) for s in voxel_map.state.shape)
