#version 460
// X = L⁻¹ P [Hᵀ H_Oᵀ] (docs/design.md §5.1), one level of the level-scheduled panel solve:
// docs/gpu.md "The algorithm". Mirrors VulkanComplianceBackend's solve dispatches
// (gpu/src/vulkan_compliance_backend.cpp): one dispatch per level of the active panels' tree.
//
// With Q = [I; L_BS] L_SS⁻¹ of each panel (compliance_partitioned_inverse.comp) the solve of a
// panel S with right-hand sides y_S (final once every descendant panel has been applied) is
//     x_S = Q_top y_S   and   y_B -= Q_bottom y_S,
// two independent products: a panel's own rows and its updates of its ancestors' rows run in the
// same dispatch. Panels of one level (height in the tree of the active panels) are independent.
//
// A level's work is a list of tasks; a task is a column chunk [c0, c1) (at most CH columns) and a
// list of pairs (f, s, a, b): apply rows a..b-1 of the Q of the panel f..f+s-1 to that panel's y.
//   a < s  (a diagonal pair, rows a..b-1 ≤ s): x(f + r) = Σ_{t ≤ r} Q(r, t) y(f + t);
//   a ≥ s  (an update pair): y(row_index[col_ptr[f] + r]) -= Σ_t Q(r, t) y(f + t), rows r in one
//          block of one target panel; all update pairs of one task hit the same rows' block, from
//          different sources of this level, and run one after the other (no atomics: deterministic).
// Rows written in a level (x of the level's panels; y of higher panels) are never read in it.
// A pair has at most R rows (the host cuts a panel's rows, and an update's rows in one target
// panel, into blocks of R). The workgroup is PARTS × R invocations: invocation (part, lane) takes
// row a + lane and the panel columns t ≡ part (mod PARTS), CH sums in registers; part 0 adds the
// other parts' sums in part order (deterministic; G columns per round through shared memory) and
// writes. So a row's serial chain is s / PARTS loads of Q, not s, and Q is
// read once per task, coalesced over the rows of each part. With PREFETCH those loads go to
// registers before the pair's waits (Q is fixed during the solve), so they overlap the wait.
//
// DATAFLOW (docs/gpu.md "One dispatch for all levels"): the host dispatches every task of every
// level at once, and a workgroup takes the next task in level order from a counter (a ticket), so a
// task only ever waits on tasks that have already started: no deadlock, whatever the device runs at
// once. Counter 1 + panel · chunks + chunk counts the finished update tasks into that panel's rows
// for that column chunk. Before a pair reads y, a task waits until its source panel has all its
// updates (the pair's wait value); before an update task writes, it waits until the updates of its
// target from the levels below have landed (sync.y of them), so updates of the same rows still run
// in level order, as with one dispatch per level: the result is the same to the bit. A finished
// update task raises its target's counter. A task's waits together take at most `polls` rounds of
// 64 polls: Mesa's llvmpipe ends every loop of an invocation once all its loops together have run
// 65535 iterations, without an error, so the rounds must leave the work loops their share. A wait
// that runs out counts itself in counters[gave_up], and the host solves again, one dispatch per
// level (then every wait is met at its first read).
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_control_flow_attributes : require
#include "compliance_buffers.glsl"

layout(local_size_x_id = 0, local_size_y = 1, local_size_z = 1) in;  // PARTS × R (host-set)

layout(push_constant, std430) uniform SolvePush {
  UintArray row_index;      // nnz(L): row of each entry, diagonal first in each column
  DoubleArray q;            // nnz(L): the panels' partitioned inverse Q, in L's positions
  Uvec4Array tasks;         // (pair_begin, pair_end, c0, c1) per task of all levels
  Uvec4Array pairs;         // two per pair: (f, s, a, b), then (col_ptr[f], rows of column f, wait key, wait value)
  WorkDoubleArray y;        // n*(m+k), column-major: right-hand sides, updated level by level
  OutDoubleArray x;         // n*(m+k), column-major: the solution on the active rows
  Uvec4Array sync;          // DATAFLOW, per task: (wait key, wait value, signal key or 0, unused)
  CounterArray counters;    // DATAFLOW: [0] the ticket, then per key its finished update tasks (zeroed)
  uint n;                   // DOFs
  uint task_base;           // first task of this level (not DATAFLOW)
  uint polls;               // DATAFLOW: rounds of 64 polls a task's waits may take together
  uint gave_up;             // DATAFLOW: the counter of the waits that ran out
} pc;

layout(constant_id = 1) const uint CH = 8;       // columns per task (registers per invocation; host-set)
layout(constant_id = 2) const uint PARTS = 1;    // invocations per row (host-set; divides the workgroup)
layout(constant_id = 3) const uint PANEL = 128;  // the widest panel (host-set)
layout(constant_id = 4) const uint G = 8;        // columns per round of the parts' reduction (host-set, ≤ CH)
layout(constant_id = 5) const bool DATAFLOW = false;  // every level in one dispatch (host-set)
layout(constant_id = 6) const bool PREFETCH = false;  // Q into registers before the waits (host-set: QN ≤ 32)
const uint R = gl_WorkGroupSize.x / PARTS;       // rows per pair at most
const uint QN = (PANEL + PARTS - 1u) / PARTS;    // a row's entries of Q per invocation at most

shared double ys[PANEL * CH];            // y of the pair's source rows: ys[t * CH + c]
shared double sums[(PARTS - 1u) * R * G + 1u];  // parts 1.., one round: sums[((part - 1) * R + lane) * G + g]
shared uint ticket;  // DATAFLOW: the task this workgroup took

// DATAFLOW: the workgroup goes on once counter `key` has reached `value` (called uniformly). What the
// counted tasks wrote to y before they raised it is then visible (y is coherent).
// A round of the wait is 64 polls written out, not a loop: llvmpipe counts the loop's iterations.
#define POLL ready = ready || atomicAdd(pc.counters.v[key], 0u) >= value;
#define POLL8 POLL POLL POLL POLL POLL POLL POLL POLL
#define POLL64 POLL8 POLL8 POLL8 POLL8 POLL8 POLL8 POLL8 POLL8
void wait_until(uint key, uint value, inout uint rounds) {
  if (gl_LocalInvocationID.x == 0u) {
    bool ready = atomicAdd(pc.counters.v[key], 0u) >= value;
    for (; !ready && rounds > 0u; --rounds) {
      POLL64
    }
    if (!ready) atomicAdd(pc.counters.v[pc.gave_up], 1u);
  }
  memoryBarrierBuffer();
  barrier();
}

void main() {
  const uint lid = gl_LocalInvocationID.x;
  const uint part = lid / R, lane = lid % R;
  uint index = pc.task_base + gl_WorkGroupID.x;
  uint polls = pc.polls;  // rounds left (invocation 0's)
  if (DATAFLOW) {
    if (lid == 0u) ticket = atomicAdd(pc.counters.v[0], 1u);
    memoryBarrierShared();
    barrier();
    index = ticket;
  }
  const uvec4 task = pc.tasks.v[index];
  const uvec4 sync = DATAFLOW ? pc.sync.v[index] : uvec4(0u);
  const uint c0 = task.z, nc = task.w - task.z;
  for (uint p = task.x; p < task.y; ++p) {  // uniform loop
    // Everything but y is fixed during the solve: the pair's record, its rows' indices and (with
    // PREFETCH) its rows of Q are read before the waits, so those loads overlap them.
    const uvec4 pair = pc.pairs.v[2u * p], at = pc.pairs.v[2u * p + 1u];
    const uint f = pair.x, s = pair.y, a = pair.z, b = pair.w, first = at.x, rows = at.y;
    const bool diagonal = a < s;
    const uint r = a + lane;
    const bool live = r < b;
    const uint end = diagonal ? r + 1u : s;  // Q_top is lower triangular
    // Column f + t of a panel holds rows - t entries (the panel's nesting): it starts at
    // first + t·rows − t(t−1)/2, and local row r sits r − t further.
    double qs[QN];  // registers: the loops over it are unrolled (a constant count, constant indices)
    if (PREFETCH)
      [[unroll]] for (uint k = 0u; k < QN; ++k) {
        const uint t = part + k * PARTS;
        qs[k] = live && t < end ? pc.q.v[first + t * rows - t * (t - 1u) / 2u + (r - t)] : 0.0;
      }
    const uint row = !diagonal && live && part == 0u ? pc.row_index.v[first + r] : 0u;
    if (DATAFLOW) wait_until(at.z, at.w, polls);  // the source panel's y is final once all its updates have landed
    for (uint i = lid; i < s; i += gl_WorkGroupSize.x)
      for (uint c = 0u; c < CH; ++c) ys[i * CH + c] = c < nc ? pc.y.v[(c0 + c) * pc.n + f + i] : 0.0;
    memoryBarrierShared();
    barrier();
    double acc[CH];
    for (uint c = 0u; c < CH; ++c) acc[c] = 0.0;
    if (live) {
      if (PREFETCH) {
        [[unroll]] for (uint k = 0u; k < QN; ++k) {
          const uint t = part + k * PARTS;
          if (t < end)
            for (uint c = 0u; c < CH; ++c) acc[c] += qs[k] * ys[t * CH + c];
        }
      } else {
        for (uint t = part; t < end; t += PARTS) {
          const double qv = pc.q.v[first + t * rows - t * (t - 1u) / 2u + (r - t)];
          for (uint c = 0u; c < CH; ++c) acc[c] += qv * ys[t * CH + c];
        }
      }
    }
    // Part 0 adds the other parts' sums in part order, G columns per round (as many as `sums` holds).
    if (PARTS > 1u) {
      for (uint g0 = 0u; g0 < CH; g0 += G) {  // uniform loop
        if (g0 > 0u) barrier();                // part 0 has read the previous round
        if (part > 0u && live)
          for (uint g = 0u; g < G && g0 + g < CH; ++g) sums[((part - 1u) * R + lane) * G + g] = acc[g0 + g];
        memoryBarrierShared();
        barrier();
        if (part == 0u && live)
          for (uint k = 1u; k < PARTS; ++k)
            for (uint g = 0u; g < G && g0 + g < CH; ++g) acc[g0 + g] += sums[((k - 1u) * R + lane) * G + g];
      }
    }
    // An update task writes its rows once their updates from the levels below have landed: only
    // now, so that wait overlaps the first pair's loads and products.
    if (DATAFLOW && sync.z != 0u && p == task.x) wait_until(sync.x, sync.y, polls);
    if (part == 0u && live) {
      if (diagonal) {
        for (uint c = 0u; c < nc; ++c) pc.x.v[(c0 + c) * pc.n + f + r] = acc[c];
      } else {
        for (uint c = 0u; c < nc; ++c) pc.y.v[(c0 + c) * pc.n + row] -= acc[c];
      }
    }
    // The next pair may update the same rows and reloads ys and sums.
    memoryBarrierBuffer();
    barrier();
  }
  if (DATAFLOW && sync.z != 0u && lid == 0u) {  // every invocation's writes are done (the barrier above)
    memoryBarrierBuffer();
    atomicAdd(pc.counters.v[sync.z], 1u);
  }
}
