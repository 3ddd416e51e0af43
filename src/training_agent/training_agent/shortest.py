"""Compiled kernels of the planner training agent (training_agent.planner): shortest paths on the cell
grid, the indicated move and the model's update, on plain arrays, so that a compiled step loop can call
them as they are.

Same results as the reference (scipy's dijkstra over the reversed move graph, numpy edge costs, the
Python rules), bit for bit:
  - edge costs: the same float operations in the same order (length * (1 + failures / scale), times the
    unknown-move factor), and a cell's refused entries summed over its in-moves in increasing source
    index, the order np.bincount adds them in;
  - distances: with positive edge costs the field any Dijkstra computes is the unique solution of
    d(target) = 0, d(v) = min over moves v -> u of fl(cost + d(u)): each settled d(u) is final, every
    move into a settled cell is relaxed once with the same rounded sum, and the minimum of the same
    rounded sums does not depend on the order they were formed in. So the heap's order (its ties)
    cannot change a distance, and scipy's field is reproduced exactly (test_planner_speed checks it);
  - the indicated move reads that field with the same tolerances and ties (a bit mask; `indicate` draws
    among them from the agent's numpy Generator, which numba draws from as numpy does, and takes the
    C atan2 Python's math.atan2 calls).

The agent's state lives in arrays: the tables (visited, block_visited, goal, failures, known: possibly
shared with other copies of the world, so nothing derived from them is cached across calls), a private
float buffer (plan-time failures, unknown-move factors, entry penalties, distances, edge costs), a
private int64 buffer (the scalars of the rules, then the heap), laid out as below, and a change log.

The change log (change_log; one per set of tables, shared by the copies that share them) lists the cells
whose inputs the kernels changed: a failure count of one of its moves (in the tables or in a frozen
episode's working copy), its visit (and so its block's), its goal flag. A repair reads the entries
written since its copy's last plan and compares only those cells with the plan, instead of every cell's
8 failure counts; entries of other copies, or of cells that changed back, compare equal and are no
change. It falls back on the full comparison when the log does not hold every change since that plan:
the ring overran (more entries than it holds), an EVERYTHING entry (tables written outside the kernels:
PlannerTrainingAgent.tables_changed), or the copy's state not marked TRACKED (its tables are not the
log's: the default of a new int_buffer). Either way the same cells are found changed.

The shared plan (planner.share_plan): copies learning into the same tables would each repair their own
field from every copy's changes, so the work per step grew with the copies. But a learning plan reads only
the tables (the unknown-move factors count when frozen, goal_known is the goal table's), so all learning
copies' plans of the same moment are the same. A learning copy's replan instead brings one shared plan
(its own buffers, of the same layout, and shared_int_buffer's stamps) up to the log's end and takes what
its rules read: the distances and entry penalties (at the runs of 8 cells the shared plan's repairs
stamped as changed since the copy's last take: a few percent of them), and the plan's failures (the
tables', copied at the cells the log lists since the copy's last plan). A frozen copy plans on its own as
before; its first own plan is a full one.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .td import NEIGHBOURS, cell_of

# The int64 state buffer: scalars, then the heap (n cells) and each cell's heap position (n).
STALE, SINCE_PLAN, HAS_TARGET, TARGET_ROW, TARGET_COL, TARGET_K, STALLED = 0, 1, 2, 3, 4, 5, 6
BLOCK, STALL_STEPS, REPLAN_AFTER, REPLANS = 7, 8, 9, 10
# The last plan: its field holds for its inputs (else the next plan is a full one), the mode it was made
# in, how many targets it had, a full plan asked for, and how many plans were repairs.
VALID, PLAN_LEARNING, PLAN_GOAL_KNOWN, TARGET_COUNT, FULL, REPAIRS = 11, 12, 13, 14, 15, 16
CHECK, MISMATCHES = 17, 18  # tests: compare every repaired field with a full plan's, count the differences
# The change log: the log holds every change to this copy's tables (else every repair compares every
# cell), the log's entry count at the last plan, and how many repairs read their changes off the log.
TRACKED, LOG_READ, LOGGED_REPAIRS = 19, 20, 21
# A copy that takes the shared plan's field: how many plans it took, the log's entry count when its plan's
# failures were last the tables' and the shared plan whose field it copied last (-1: not known, copied
# whole). The shared plan: the last of its plans that changed the whole field.
SHARED, FAILURES_READ, TAKEN, FIELD_RESET = 22, 23, 24, 25
HEAP = 28
# After the scalars, n cells each: heap, heap positions, the targets, the visited and goal tables at the
# plan, marks, a list of cells; then the block table at the plan (at most n blocks).
POS, TARGETS, PLAN_VISITED, PLAN_GOAL, MARK, LIST, PLAN_BLOCKS = 1, 2, 3, 4, 5, 6, 7
# The float64 parameter vector: grid frame, planner parameters, the 8 step lengths.
ORIGIN_X, ORIGIN_Y, CELL, SCALE, REFUSE_LIMIT, LENGTHS = 0, 1, 2, 3, 4, 8
# The private float buffer, per cell count n: plan failures [0, 8n), unknown factors [8n, 16n),
# entry penalties [16n, 17n), distances [17n, 18n), edge costs [18n, 26n), refused entries [26n, 27n).
FLOAT_SLOTS = 27

DC = np.ascontiguousarray(NEIGHBOURS[:, 0], dtype=np.int64)
DR = np.ascontiguousarray(NEIGHBOURS[:, 1], dtype=np.int64)


def int_buffer(n: int) -> np.ndarray:
    return np.zeros(HEAP + (PLAN_BLOCKS + 1) * n, dtype=np.int64)


def shared_int_buffer(n: int) -> np.ndarray:
    """The shared plan's int buffer: int_buffer's, then, for each run of 8 cells, the last plan that
    changed a distance or entry penalty among them (a copy taking the field copies only those runs)."""
    return np.zeros(HEAP + (PLAN_BLOCKS + 1) * n + (n + 7) // 8, dtype=np.int64)


# The change log: log[0] counts the entries ever written; the last len(log) - 1 of them are kept in a
# ring at log[1 + j % (len(log) - 1)]: a flat cell index, or EVERYTHING (any cell may have changed).
EVERYTHING = -1


def change_log(n: int) -> np.ndarray:
    """A change log for tables of n cells: room for the entries of many steps of many copies (a repair
    that finds its entries overrun compares every cell)."""
    return np.zeros(1 + 2 * n + 256, dtype=np.int64)


@numba.njit(cache=True, nogil=True, inline="always")
def log_change(log, i):
    """The inputs of cell i (flat index; EVERYTHING: of any cell) changed."""
    j = log[0]
    log[1 + j % (log.shape[0] - 1)] = i
    log[0] = j + 1


# -- shortest paths ----------------------------------------------------------------------------
@numba.njit(cache=True, nogil=True, inline="always")
def _sift_up(heap, pos, dist, i):
    node = heap[i]
    d = dist[node]
    while i > 0:
        parent = (i - 1) >> 1
        other = heap[parent]
        if dist[other] <= d:
            break
        heap[i] = other
        pos[other] = i
        i = parent
    heap[i] = node
    pos[node] = i


@numba.njit(cache=True, nogil=True, inline="always")
def _sift_down(heap, pos, dist, size):
    node = heap[0]
    d = dist[node]
    i = 0
    while True:
        child = 2 * i + 1
        if child >= size:
            break
        if child + 1 < size and dist[heap[child + 1]] < dist[heap[child]]:
            child += 1
        if dist[heap[child]] >= d:
            break
        heap[i] = heap[child]
        pos[heap[i]] = i
        i = child
    heap[i] = node
    pos[node] = i


@numba.njit(cache=True, nogil=True)
def grid_dijkstra(costs, sources, dist, heap, pos):
    """Distance of every cell to the nearest source cell along the 8-neighbour moves.

    costs (rows, cols, 8): the cost of the move from a cell to its neighbour k (NEIGHBOURS order),
    positive; sources (rows * cols,) bool; dist (rows * cols,) out (inf where no source is reachable);
    heap, pos (rows * cols,) int64 scratch. The same field as scipy's dijkstra(min_only=True) of the
    reversed graph: the search runs from the sources backwards along the moves.
    """
    n = costs.shape[0] * costs.shape[1]
    size = 0
    for i in range(n):
        pos[i] = -1  # -1: not reached, -2: settled, else its place in the heap
        dist[i] = np.inf
    for i in range(n):
        if sources[i]:
            dist[i] = 0.0
            heap[size] = i
            pos[i] = size
            size += 1  # all at 0: already a heap
    _wave(costs, dist, heap, pos, size, np.zeros(0, dtype=np.int64), 0)


@numba.njit(cache=True, nogil=True)
def _wave(costs, dist, heap, pos, size, stamps, version):
    """Dijkstra from the cells in the heap (keyed by dist): settle in increasing distance, relaxing the
    moves into each settled cell. Cells outside the heap keep their distance unless it improves; stamps
    (unless empty): the runs of 8 cells whose distance changed get version."""
    rows, cols = costs.shape[0], costs.shape[1]
    while size > 0:
        v = heap[0]
        size -= 1
        pos[v] = -2
        if size > 0:
            heap[0] = heap[size]
            pos[heap[0]] = 0
            _sift_down(heap, pos, dist, size)
        d = dist[v]
        r, c = v // cols, v % cols
        for k in range(8):
            rs, cs = r - DR[k], c - DC[k]  # the cell whose move k leads into v
            if rs < 0 or rs >= rows or cs < 0 or cs >= cols:
                continue
            s = rs * cols + cs
            if pos[s] == -2:
                continue
            nd = d + costs[rs, cs, k]
            if nd < dist[s]:
                dist[s] = nd
                if stamps.shape[0] != 0:
                    stamps[s >> 3] = version
                if pos[s] < 0:
                    heap[size] = s
                    pos[s] = size
                    size += 1
                _sift_up(heap, pos, dist, pos[s])


# -- the planner's model ------------------------------------------------------------------------
# The 8 cells whose move leads into (r, c), in increasing flat index (the order np.bincount adds the
# refused entries in): their offsets, and the move k from each.
_SOURCE_ROWS = np.array([-1, -1, -1, 0, 0, 1, 1, 1], dtype=np.int64)
_SOURCE_COLS = np.array([-1, 0, 1, -1, 1, -1, 0, 1], dtype=np.int64)
_SOURCE_K = np.array([[tuple(m) for m in NEIGHBOURS.tolist()].index((-b, -a))
                      for a, b in zip(_SOURCE_ROWS.tolist(), _SOURCE_COLS.tolist(), strict=True)],
                     dtype=np.int64)


@numba.njit(cache=True, nogil=True)
def refused_into(failures, out):
    """Failed entries into each cell, summed over the moves into it (out: rows * cols)."""
    rows, cols = failures.shape[0], failures.shape[1]
    for r in range(rows):
        for c in range(cols):
            total = 0.0
            for j in range(8):
                rs, cs = r + _SOURCE_ROWS[j], c + _SOURCE_COLS[j]
                if 0 <= rs < rows and 0 <= cs < cols:
                    total += failures[rs, cs, _SOURCE_K[j]]
            out[r * cols + c] = total


@numba.njit(cache=True, nogil=True)
def any_true(flags):
    """flags.any() of a bool array, in vectorisable chunks."""
    flat = flags.ravel()
    n = flat.shape[0]
    for start in range(0, n, 256):
        found = False
        for i in range(start, min(n, start + 256)):
            found |= flat[i]
        if found:
            return True
    return False


@numba.njit(cache=True, nogil=True)
def _segment(state, n, which):
    return state[HEAP + which * n:HEAP + (which + 1) * n]


@numba.njit(cache=True, nogil=True)
def _is_target(i, cols, goal_known, flat_goal, block_visited, b, refused, limit):
    if goal_known:
        return flat_goal[i]
    return not block_visited[(i // cols) // b, (i % cols) // b] and refused < limit


@numba.njit(cache=True, nogil=True)
def _edge_cost(learning, flat_failures, unknown, entry, params, rows, cols, i, k):
    """The cost of the move k out of cell i (inside the grid), as edge_costs forms it."""
    r2, c2 = i // cols + DR[k], i % cols + DC[k]
    f = flat_failures[i * 8 + k] + entry[r2 * cols + c2]
    cost = params[LENGTHS + k] * (1.0 + f / params[SCALE])
    if not learning:
        cost *= unknown[i * 8 + k]
    return cost


@numba.njit(cache=True, nogil=True)
def _inside(rows, cols, i, k):
    r2, c2 = i // cols + DR[k], i % cols + DC[k]
    return 0 <= r2 < rows and 0 <= c2 < cols


@numba.njit(cache=True, nogil=True)
def _full_plan(learning, visited, block_visited, goal, failures, work, state, params, goal_known):
    """Everything from the tables: refused entries, entry penalties, targets, edge costs, the field."""
    rows, cols = visited.shape
    n = rows * cols
    unknown = work[8 * n:16 * n]
    entry = work[16 * n:17 * n]
    dist = work[17 * n:18 * n]
    costs = work[18 * n:26 * n]
    refused = work[26 * n:27 * n]
    targets = _segment(state, n, TARGETS)
    plan_visited = _segment(state, n, PLAN_VISITED)
    plan_goal = _segment(state, n, PLAN_GOAL)
    plan_blocks = _segment(state, n, PLAN_BLOCKS)
    refused_into(failures, refused)
    flat_visited, flat_goal, flat_failures = visited.ravel(), goal.ravel(), failures.ravel()
    b, limit = state[BLOCK], params[REFUSE_LIMIT]
    count = 0
    for i in range(n):
        targets[i] = _is_target(i, cols, goal_known, flat_goal, block_visited, b, refused[i], limit)
        count += targets[i]
        entry[i] = 0.0 if flat_visited[i] else refused[i]
        plan_visited[i], plan_goal[i] = flat_visited[i], flat_goal[i]
    flat_blocks = block_visited.ravel()
    for j in range(flat_blocks.shape[0]):
        plan_blocks[j] = flat_blocks[j]
    state[TARGET_COUNT], state[PLAN_LEARNING], state[PLAN_GOAL_KNOWN] = count, learning, goal_known
    state[FULL] = 0
    if count == 0:
        return
    for i in range(n):
        for k in range(8):
            if _inside(rows, cols, i, k):
                costs[i * 8 + k] = _edge_cost(learning, flat_failures, unknown, entry, params, rows, cols, i,
                                              k)
    grid_dijkstra(costs.reshape((rows, cols, 8)), targets, dist, state[HEAP:HEAP + n],
                  _segment(state, n, POS))


@numba.njit(cache=True, nogil=True)
def _mark(mark, cells, size, i, bit):
    """Set a mark bit of cell i; a cell enters the list once, at its first mark. Returns the list size."""
    if mark[i] == 0:
        cells[size] = i
        size += 1
    mark[i] |= bit
    return size


# Mark bits of the repair: the cell's inputs changed, its moves' costs may have, it rose, it fell, it lost
# its support in the field (its distance rises), it waits in the heap of that search.
_INPUTS, _MOVES, _ROSE, _FELL, _LOST, _QUEUED = 1, 2, 4, 8, 16, 32


@numba.njit(cache=True, nogil=True, inline="always")
def _compare_cell(mark, cells, size, i, rows, cols, flat_failures, plan_failures, flat_visited, plan_visited,
                  flat_goal, plan_goal, goal_known):
    """Mark what changed at cell i since the plan: its moves' failures (its moves' costs, their targets'
    refused entries), its visit (its entry penalty), its goal flag (its target status)."""
    base = i * 8
    for k in range(8):
        if flat_failures[base + k] != plan_failures[base + k]:
            size = _mark(mark, cells, size, i, _MOVES)
            r2, c2 = i // cols + DR[k], i % cols + DC[k]
            if 0 <= r2 < rows and 0 <= c2 < cols:
                size = _mark(mark, cells, size, r2 * cols + c2, _INPUTS)
    if flat_visited[i] != plan_visited[i] or (goal_known and flat_goal[i] != plan_goal[i]):
        size = _mark(mark, cells, size, i, _INPUTS)
    return size


@numba.njit(cache=True, nogil=True, inline="always")
def _mark_block(mark, cells, size, q, b, bcols, rows, cols):
    """Mark the inputs of every cell of block q (b x b cells, bcols blocks a row) as changed: a block's
    visit changes its cells' target status."""
    for r in range((q // bcols) * b, min(rows, (q // bcols + 1) * b)):
        for c in range((q % bcols) * b, min(cols, (q % bcols + 1) * b)):
            size = _mark(mark, cells, size, r * cols + c, _INPUTS)
    return size


@numba.njit(cache=True, nogil=True)
def _logged_complete(state, log, n, read):
    """Whether the log's entries since entry `read` hold every change since (see the module docstring)."""
    if state[TRACKED] == 0:
        return False
    total, ring = log[0], log.shape[0] - 1
    if read > total or total - read > ring:
        return False
    for j in range(read, total):
        i = log[1 + j % ring]
        if i < 0 or i >= n:
            return False
    return True


@numba.njit(cache=True, nogil=True)
def _repair(learning, visited, block_visited, goal, failures, work, state, params, goal_known, log):
    """The field of the new inputs from the last plan's, changing only what changed (the same fixpoint
    the full plan computes: see the module docstring). Returns False, having changed nothing that a full
    plan does not recompute, when too much changed for a repair to pay."""
    rows, cols = visited.shape
    n = rows * cols
    plan_failures = work[0:8 * n]
    unknown = work[8 * n:16 * n]
    entry = work[16 * n:17 * n]
    dist = work[17 * n:18 * n]
    costs = work[18 * n:26 * n]
    refused = work[26 * n:27 * n]
    targets = _segment(state, n, TARGETS)
    plan_visited = _segment(state, n, PLAN_VISITED)
    plan_goal = _segment(state, n, PLAN_GOAL)
    plan_blocks = _segment(state, n, PLAN_BLOCKS)
    mark = _segment(state, n, MARK)
    cells = _segment(state, n, LIST)
    heap = state[HEAP:HEAP + n]
    pos = _segment(state, n, POS)
    stamps, version = state[HEAP + (PLAN_BLOCKS + 1) * n:], state[REPLANS] + 1  # (the shared plan's)
    stamped = stamps.shape[0] != 0
    flat_visited, flat_goal, flat_failures = visited.ravel(), goal.ravel(), failures.ravel()
    b, limit = state[BLOCK], params[REFUSE_LIMIT]
    budget = n // 4
    size = 0
    flat_blocks = block_visited.ravel()
    bcols = block_visited.shape[1]
    # 1. What changed since the plan: failures (the move's cost, the target's refused entries), visits
    # (entry penalties), goal cells or visited blocks (targets). The cells the log lists, when it holds
    # every change since the plan; else every cell.
    logged = _logged_complete(state, log, n, state[LOG_READ])
    if logged:
        ring = log.shape[0] - 1
        for j in range(state[LOG_READ], log[0]):
            i = log[1 + j % ring]
            size = _compare_cell(mark, cells, size, i, rows, cols, flat_failures, plan_failures, flat_visited,
                                 plan_visited, flat_goal, plan_goal, goal_known)
            q = (i // cols) // b * bcols + (i % cols) // b  # a block's visit comes with a cell's
            if flat_blocks[q] != plan_blocks[q]:
                plan_blocks[q] = flat_blocks[q]
                if not goal_known:
                    size = _mark_block(mark, cells, size, q, b, bcols, rows, cols)
            if size > budget:
                break
    else:
        for i in range(n):
            size = _compare_cell(mark, cells, size, i, rows, cols, flat_failures, plan_failures, flat_visited,
                                 plan_visited, flat_goal, plan_goal, goal_known)
            if size > budget:
                break
        if not goal_known and size <= budget:
            for j in range(flat_blocks.shape[0]):
                if flat_blocks[j] != plan_blocks[j]:
                    size = _mark_block(mark, cells, size, j, b, bcols, rows, cols)
    if size > budget:
        for j in range(size):
            mark[cells[j]] = 0
        return False
    # 2. The changed cells' refused entries, entry penalties and target status; the moves into a cell whose
    # entry penalty changed change cost too.
    count = state[TARGET_COUNT]
    j = 0
    while j < size:
        i = cells[j]
        j += 1
        if not mark[i] & _INPUTS:
            continue
        r, c = i // cols, i % cols
        total = 0.0
        for m in range(8):
            rs, cs = r + _SOURCE_ROWS[m], c + _SOURCE_COLS[m]
            if 0 <= rs < rows and 0 <= cs < cols:
                total += flat_failures[(rs * cols + cs) * 8 + _SOURCE_K[m]]
        refused[i] = total
        new_entry = 0.0 if flat_visited[i] else total
        if new_entry != entry[i]:
            entry[i] = new_entry
            if stamped:
                stamps[i >> 3] = version
            for k in range(8):
                rs, cs = r - DR[k], c - DC[k]
                if 0 <= rs < rows and 0 <= cs < cols:
                    size = _mark(mark, cells, size, rs * cols + cs, _MOVES)
        target = _is_target(i, cols, goal_known, flat_goal, block_visited, b, total, limit)
        if target != (targets[i] != 0):
            count += 1 if target else -1
            targets[i] = target
            mark[i] |= _FELL if target else _ROSE
        plan_visited[i], plan_goal[i] = flat_visited[i], flat_goal[i]
    if not logged:  # (read off the log, the changed blocks are already the plan's)
        for q in range(flat_blocks.shape[0]):
            plan_blocks[q] = flat_blocks[q]
    state[TARGET_COUNT] = count
    # 3. New costs of the moves out of the marked cells: a dearer move may cost a cell its distance, a
    # cheaper one may lower it.
    for j in range(size):
        i = cells[j]
        if not mark[i] & _MOVES:
            continue
        for k in range(8):
            if _inside(rows, cols, i, k):
                cost = _edge_cost(learning, flat_failures, unknown, entry, params, rows, cols, i, k)
                if cost > costs[i * 8 + k]:
                    mark[i] |= _ROSE
                elif cost < costs[i * 8 + k]:
                    mark[i] |= _FELL
                costs[i * 8 + k] = cost
    if count == 0:  # no targets: the rules' zero field, and the plan's failures stay as they were
        for j in range(size):
            mark[cells[j]] = 0
        state[VALID] = 0
        dist[:] = 0.0
        state[FIELD_RESET] = version
        return True
    for j in range(size):
        i = cells[j]
        for k in range(8):
            plan_failures[i * 8 + k] = flat_failures[i * 8 + k]
    grid = costs.reshape((rows, cols, 8))
    # 4. The cells whose distance rises: in increasing (old) distance, a cell that rose loses its
    # distance unless it is a target or a move to a cell that kept its distance still gives it.
    for i in range(n):
        pos[i] = -1  # (a full plan leaves its settled cells at -2)
    hsize = 0
    for j in range(size):
        i = cells[j]
        if mark[i] & _ROSE:
            mark[i] |= _QUEUED
            heap[hsize] = i
            pos[i] = hsize
            hsize += 1
            _sift_up(heap, pos, dist, hsize - 1)
    lost = size  # the cells that lost their distance are listed after the marked ones
    while hsize > 0:
        v = heap[0]
        hsize -= 1
        if hsize > 0:
            heap[0] = heap[hsize]
            pos[heap[0]] = 0
            _sift_down(heap, pos, dist, hsize)
        pos[v] = -1
        if targets[v]:
            continue
        d = dist[v]
        held = False
        for k in range(8):
            if _inside(rows, cols, v, k):
                u = (v // cols + DR[k]) * cols + v % cols + DC[k]
                if not mark[u] & _LOST and costs[v * 8 + k] + dist[u] <= d:
                    held = True
                    break
        if held:
            continue
        if mark[v] == 0:
            cells[lost] = v
            lost += 1
        mark[v] |= _LOST
        r, c = v // cols, v % cols
        for k in range(8):  # the cells whose distance it may have given
            rs, cs = r - DR[k], c - DC[k]
            if 0 <= rs < rows and 0 <= cs < cols:
                s = rs * cols + cs
                if not mark[s] & (_LOST | _QUEUED) and costs[s * 8 + k] + d <= dist[s]:
                    if mark[s] == 0:
                        cells[lost] = s
                        lost += 1
                    mark[s] |= _QUEUED
                    heap[hsize] = s
                    pos[s] = hsize
                    hsize += 1
                    _sift_up(heap, pos, dist, hsize - 1)
    # 5. Dijkstra from the cells whose distance changed: the lost ones from what the others still give,
    # the cheaper moves' cells, the new targets.
    for j in range(lost):
        v = cells[j]
        if mark[v] & _LOST:
            dist[v] = np.inf
            if stamped:
                stamps[v >> 3] = version
    for j in range(lost):
        v = cells[j]
        if targets[v]:
            best = 0.0
        elif mark[v] & (_LOST | _FELL):
            best = dist[v]
            for k in range(8):
                if _inside(rows, cols, v, k):
                    u = (v // cols + DR[k]) * cols + v % cols + DC[k]
                    value = costs[v * 8 + k] + dist[u]
                    if value < best:
                        best = value
        else:
            continue
        if best < dist[v]:
            dist[v] = best
            if stamped:
                stamps[v >> 3] = version
            if pos[v] < 0:
                heap[hsize] = v
                pos[v] = hsize
                hsize += 1
            _sift_up(heap, pos, dist, pos[v])
    for j in range(lost):
        mark[cells[j]] = 0
    _wave(grid, dist, heap, pos, hsize, stamps, version)
    state[REPAIRS] += 1
    state[LOGGED_REPAIRS] += logged
    return True


@numba.njit(cache=True, nogil=True)
def _plan(learning, visited, block_visited, goal, failures, work, state, params, goal_known, log):
    """A repair of the state's last field where it holds and little changed, else a full plan; read up to
    the log's end."""
    rows, cols = visited.shape
    n = rows * cols
    full = (state[VALID] == 0 or state[FULL] != 0 or state[PLAN_LEARNING] != learning
            or state[PLAN_GOAL_KNOWN] != goal_known)
    if full or not _repair(learning, visited, block_visited, goal, failures, work, state, params, goal_known,
                           log):
        _full_plan(learning, visited, block_visited, goal, failures, work, state, params, goal_known)
        state[FIELD_RESET] = state[REPLANS] + 1
        if state[TARGET_COUNT] == 0:
            state[VALID] = 0
            work[17 * n:18 * n] = 0.0
        else:
            state[VALID] = 1
            work[0:8 * n] = failures.ravel()
    if state[CHECK] != 0 and state[VALID] != 0:  # tests: the field against a full plan's
        dist = work[17 * n:18 * n].copy()
        _full_plan(learning, visited, block_visited, goal, failures, work, state, params, goal_known)
        for i in range(n):
            if dist[i] != work[17 * n + i]:
                state[MISMATCHES] += 1
                state[FIELD_RESET] = state[REPLANS] + 1
                break
    state[LOG_READ] = log[0]
    state[REPLANS] += 1


@numba.njit(cache=True, nogil=True)
def _copy_field(work, state, shared_work, shared_state, n):
    """The shared plan's entry penalties and distances into the copy's: the runs of 8 cells that changed
    since the copy's last take, or all of them (a whole field changed since, or it was not taken)."""
    taken = state[TAKEN]
    if taken < 0 or taken < shared_state[FIELD_RESET]:
        work[16 * n:18 * n] = shared_work[16 * n:18 * n]
    else:
        stamps = shared_state[HEAP + (PLAN_BLOCKS + 1) * n:]
        for q in range(stamps.shape[0]):
            if stamps[q] > taken:
                for i in range(q * 8, min(n, q * 8 + 8)):
                    work[16 * n + i] = shared_work[16 * n + i]
                    work[17 * n + i] = shared_work[17 * n + i]
    state[TAKEN] = shared_state[REPLANS]


@numba.njit(cache=True, nogil=True)
def _take_shared(visited, block_visited, goal, failures, work, state, params, goal_known, log, shared_work,
                 shared_state):
    """A learning copy's plan from the shared plan (see the module docstring): the shared field brought up
    to the log's end, and what the copy's rules read of it (best_moves, direction): the distances, the
    entry penalties and, when the plan holds, the plan's failures (the tables', copied where the log says
    they changed since the copy's last). The copy's own repair bookkeeping is not of this field: its next
    own plan (frozen) is a full one."""
    n = visited.shape[0] * visited.shape[1]
    shared_state[CHECK] = state[CHECK]
    mismatches = shared_state[MISMATCHES]
    _plan(True, visited, block_visited, goal, failures, shared_work, shared_state, params, goal_known, log)
    state[MISMATCHES] += shared_state[MISMATCHES] - mismatches
    _copy_field(work, state, shared_work, shared_state, n)
    state[VALID], state[FULL] = shared_state[VALID], 1
    state[SHARED] += 1
    if state[VALID] == 0:  # (no targets: the plan's failures stay the last plan's, as a plan leaves them)
        return
    read = state[FAILURES_READ]
    if read >= 0 and _logged_complete(state, log, n, read):
        flat = failures.ravel()
        ring = log.shape[0] - 1
        for j in range(read, log[0]):
            i = log[1 + j % ring]
            work[i * 8:i * 8 + 8] = flat[i * 8:i * 8 + 8]
    else:
        work[0:8 * n] = failures.ravel()
    state[FAILURES_READ] = log[0]


@numba.njit(cache=True, nogil=True)
def replan(learning, visited, block_visited, goal, failures, work, state, params, goal_known, log,
           shared_work, shared_state):
    """PlannerTrainingAgent.replan: entry penalties, targets (goal cells once known, else the exploration
    targets), edge costs, and the distance field; the plan's failures and counters as the rules keep them.
    A repair of the last plan's field where it holds and little changed, else a full plan. log: the
    tables' change log (the plan reads it up to its end); shared_work, shared_state: the plan shared by
    the copies learning into these tables (empty: none), which a learning copy takes its field from."""
    if learning and shared_state.shape[0] != 0:
        _take_shared(visited, block_visited, goal, failures, work, state, params, goal_known, log,
                     shared_work, shared_state)
        state[REPLANS] += 1
    else:
        _plan(learning, visited, block_visited, goal, failures, work, state, params, goal_known, log)
        state[FAILURES_READ] = state[TAKEN] = -1  # (this plan's own: of a working copy, maybe)
    state[STALE] = 0
    if state[VALID] != 0:
        state[SINCE_PLAN] = 0


@numba.njit(cache=True, nogil=True)
def _explorable(block_visited, failures, b, scale, row, col, k):
    r, c = row + DR[k], col + DC[k]
    return not block_visited[r // b, c // b] and failures[row, col, k] < scale


@numba.njit(cache=True, nogil=True)
def has_open_unvisited_neighbour(block_visited, failures, b, scale, row, col):
    rows, cols = failures.shape[0], failures.shape[1]
    for k in range(8):
        r, c = row + DR[k], col + DC[k]
        if 0 <= r < rows and 0 <= c < cols and _explorable(block_visited, failures, b, scale, row, col, k):
            return True
    return False


@numba.njit(cache=True, nogil=True)
def best_moves(block_visited, failures, work, state, params, row, col, local):
    """The neighbours of least cost (+ distance, unless local): (the first of them, the cost, the bit
    mask of all within 1e-9), as PlannerTrainingAgent's rules compare them."""
    rows, cols = failures.shape[0], failures.shape[1]
    n = rows * cols
    b, scale = state[BLOCK], params[SCALE]
    best_k, best_value, ties = -1, np.inf, 0
    i = row * cols + col
    for k in range(8):
        r, c = row + DR[k], col + DC[k]
        if not (0 <= r < rows and 0 <= c < cols):
            continue
        if local and not _explorable(block_visited, failures, b, scale, row, col, k):
            continue
        # Failures since the plan count at once; a forgiven move keeps its planned cost until the next plan.
        f = max(failures[row, col, k], work[i * 8 + k]) + work[16 * n + r * cols + c]
        cost = params[LENGTHS + k] * (1.0 + f / scale) * work[8 * n + i * 8 + k]
        value = cost if local else cost + work[17 * n + r * cols + c]
        if value < best_value - 1e-9:
            best_k, best_value, ties = k, value, 1 << k
        elif abs(value - best_value) <= 1e-9:
            ties |= 1 << k
    return best_k, best_value, ties


@numba.njit(cache=True, nogil=True)
def direction(x, y, learning, visited, block_visited, goal, failures, work, state, params, log, shared_work,
              shared_state):
    """PlannerTrainingAgent.direction up to the seeded tie-break: visit, plan when the rules say so, and
    the best moves. Returns (row, col, best_k, ties mask); failures is the working copy the costs read,
    log the tables' change log."""
    rows, cols = visited.shape
    n = rows * cols
    row, col = cell_of(params[ORIGIN_X], params[ORIGIN_Y], params[CELL], rows, cols, x, y)
    b = state[BLOCK]
    if learning and not visited[row, col]:
        visited[row, col] = True
        block_visited[row // b, col // b] = True
        log_change(log, row * cols + col)
    goal_known = any_true(goal)
    exploring = not goal_known
    local = exploring and has_open_unvisited_neighbour(block_visited, failures, b, params[SCALE], row, col)
    here = 17 * n + row * cols + col
    if not local and (state[STALE] != 0 or (exploring and work[here] == 0.0)):
        replan(learning, visited, block_visited, goal, failures, work, state, params, goal_known, log,
               shared_work, shared_state)
    best_k, best_value, ties = best_moves(block_visited, failures, work, state, params, row, col, local)
    if not local and best_value > work[here] + 1e-6:
        # The planned way got dearer since the plan: plan again, or two cells can point at each other.
        replan(learning, visited, block_visited, goal, failures, work, state, params, goal_known, log,
               shared_work, shared_state)
        best_k, best_value, ties = best_moves(block_visited, failures, work, state, params, row, col, local)
    return row, col, best_k, ties


@numba.njit(cache=True, nogil=True)
def aim(state, params, row, col, k, x, y):
    """Keep (row, col, k) as the last indication (a new one restarts the stall count); the centre of the
    neighbour cell it points at."""
    if state[HAS_TARGET] == 0 or state[TARGET_ROW] != row or state[TARGET_COL] != col or state[TARGET_K] != k:
        state[HAS_TARGET], state[TARGET_ROW], state[TARGET_COL], state[TARGET_K] = 1, row, col, k
        state[STALLED] = 0
    kk = k % 8
    cell = params[CELL]
    return (params[ORIGIN_X] + (col + DC[kk] + 0.5) * cell, params[ORIGIN_Y] + (row + DR[kk] + 0.5) * cell)


@numba.njit(cache=True, nogil=True)
def _count_failure(goal, working, state, row, col, collided, moved, log):
    """A failed step from the cell of the last indication (PlannerTrainingAgent._count_failure)."""
    if state[HAS_TARGET] == 0 or state[TARGET_ROW] != row or state[TARGET_COL] != col:
        return
    if moved and not collided:
        if any_true(goal):
            return  # with a route known, slow progress (turning through a door) is no failure
        state[STALLED] += 1
        if state[STALLED] < state[STALL_STEPS]:
            return
    state[STALLED] = 0
    working[row, col, state[TARGET_K] % 8] += 1.0
    log_change(log, row * working.shape[1] + col)
    state[SINCE_PLAN] += 1
    if state[SINCE_PLAN] >= state[REPLAN_AFTER]:
        state[STALE] = 1


@numba.njit(cache=True, nogil=True)
def update(x, y, next_x, next_y, reached, collided, moved, learning, visited, block_visited, goal, failures,
           working, known, state, params, log):
    """PlannerTrainingAgent.update (the caller skips it when frozen without working memory); the cells it
    changes go into log, the tables' change log."""
    rows, cols = visited.shape
    ox, oy, size = params[ORIGIN_X], params[ORIGIN_Y], params[CELL]
    r, c = cell_of(ox, oy, size, rows, cols, x, y)
    r2, c2 = cell_of(ox, oy, size, rows, cols, next_x, next_y)
    same = r == r2 and c == c2
    if not learning:  # frozen: only this episode's copy of the failures changes
        if same:
            _count_failure(goal, working, state, r, c, collided, moved, log)
        return
    if reached and not goal[r2, c2]:
        goal[r2, c2] = True
        log_change(log, r2 * cols + c2)
        state[STALE] = 1
    if not same:
        for k in range(8):
            if DR[k] == r2 - r and DC[k] == c2 - c:
                known[r, c, k] = True
                before = failures[r, c, k]
                failures[r, c, k] = before * 0.5  # it works: forgive half its failures
                if failures[r, c, k] != before:
                    log_change(log, r * cols + c)
                break
        if not visited[r2, c2]:
            b = state[BLOCK]
            visited[r2, c2] = True
            block_visited[r2 // b, c2 // b] = True
            log_change(log, r2 * cols + c2)
        return
    _count_failure(goal, working, state, r, c, collided, moved, log)


@numba.njit(cache=True, nogil=True)
def indicate(x, y, learning, visited, block_visited, goal, failures, work, state, params, rng, log,
             shared_work, shared_state):
    """PlannerTrainingAgent.direction: the direction (rad) to the centre of the next cell of a shortest
    path; ties among the best moves drawn from rng, in increasing k, as numpy draws them."""
    row, col, k, ties = direction(x, y, learning, visited, block_visited, goal, failures, work, state, params,
                                  log, shared_work, shared_state)
    if ties & (ties - 1):  # more than one
        count = 0
        for j in range(8):
            count += (ties >> j) & 1
        pick = rng.integers(0, count)
        for j in range(8):
            if (ties >> j) & 1:
                if pick == 0:
                    k = j
                    break
                pick -= 1
    tx, ty = aim(state, params, row, col, k, x, y)
    return math.atan2(ty - y, tx - x)
