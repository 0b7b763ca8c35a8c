#version 460
// X_c = L⁻¹ P h_c for every constraint column c (rows of H, then of H_O): DESIGN.md §5.
// Mirrors VulkanComplianceBackend::compute() (gpu/src/vulkan_compliance_backend.cpp), first dispatch.
//
// v2: panel (supernodal) column solve. One workgroup per column c. The host splits L into panels:
// runs of consecutive columns f..l-1 with parent(t) = t+1 and nested patterns, i.e. column t holds
// the rows t..l-1 followed by the same "below" rows B (a supernode, Ng & Peyton 1993; Davis 2006
// "Direct Methods for Sparse Linear Systems" §4.8), at most gl_WorkGroupSize.x columns wide. The
// column's elimination-tree reach (Gilbert & Peierls 1988) then is a list of segments (j, l), the
// nodes j..l-1 of one panel, ascending (a topological order because parent(t) > t). Per segment:
//   1. x_S (S = j..l-1) is loaded into shared memory, one invocation per row;
//   2. dense lower-triangular solve of L_SS x_S = x_S in shared memory: one workgroup barrier per
//      column of the block, the next column's L entry prefetched before the barrier;
//   3. x_B -= L_BS x_S: one dot product per below row (independent, coalesced over rows, no
//      atomics), then a buffer barrier before the next segment reads x.
// v1 needed one barrier with global-memory round trips per reach node; v2 needs ~3 per segment
// plus a shared-memory barrier per in-panel column.
#extension GL_GOOGLE_include_directive : require
#include "compliance_push_constants.glsl"

layout(local_size_x_id = 0, local_size_y = 1, local_size_z = 1) in;  // size: specialization constant 0

shared double xs[gl_WorkGroupSize.x];  // x of the segment's rows
shared uint cp[gl_WorkGroupSize.x];    // col_ptr of the segment's columns

void main() {
  const uint c = gl_WorkGroupID.x;  // uniform in the workgroup: early exit keeps barriers uniform
  if (c >= pc.num_columns) return;
  const uint lid = gl_LocalInvocationID.x;
  const uint wg = gl_WorkGroupSize.x;
  const uint base = c * pc.n;
  const bool llt = pc.is_ldlt == 0u;

  // Dense column of X: zero outside the reach, so the Gram pass may read any DOF.
  for (uint i = lid; i < pc.n; i += wg) pc.x.v[base + i] = 0.0;
  memoryBarrierBuffer();
  barrier();
  // Scatter P h_c (distinct DOFs per column: no conflicting writes).
  const uint hb = pc.h_ptr.v[c];
  const uint he = pc.h_ptr.v[c + 1];
  for (uint p = hb + lid; p < he; p += wg) pc.x.v[base + pc.h_index.v[p]] = pc.h_value.v[p];
  memoryBarrierBuffer();
  barrier();

  const uint gb = pc.seg_ptr.v[c];
  const uint ge = pc.seg_ptr.v[c + 1];
  for (uint g = gb; g < ge; ++g) {
    const uint j = pc.seg.v[2u * g];
    const uint l = pc.seg.v[2u * g + 1u];
    const uint s = l - j;  // 1 ≤ s ≤ wg (host-checked)
    const bool own = lid < s;
    xs[lid] = own ? pc.x.v[base + j + lid] : 0.0;
    cp[lid] = own ? pc.col_ptr.v[j + lid] : 0u;
    memoryBarrierShared();
    barrier();

    // 2. L_SS x_S = x_S, column by column: step q eliminates column t = j+q from rows t+1..l-1.
    //    L(j+lid, j+q) lies at cp[q] + (lid - q). Invocation q never writes in step q.
    double lv = (own && lid > 0u) ? pc.values.v[cp[0] + lid] : 0.0;
    double dg = llt ? pc.values.v[cp[0]] : 1.0;
    for (uint q = 0u; q + 1u < s; ++q) {
      const double xt = xs[q] / dg;
      double lv_next = 0.0;
      double dg_next = 1.0;
      if (q + 2u < s) {  // prefetch the next step's entries: their latency overlaps the barrier
        if (own && lid > q + 1u) lv_next = pc.values.v[cp[q + 1u] + lid - q - 1u];
        if (llt) dg_next = pc.values.v[cp[q + 1u]];
      }
      if (own && lid > q) xs[lid] -= lv * xt;
      memoryBarrierShared();
      barrier();
      lv = lv_next;
      dg = dg_next;
    }
    // LLᵀ: the diagonal division of every row at once (each row's value is final here).
    if (own) {
      double xv = xs[lid];
      if (llt) xv /= pc.values.v[cp[lid]];
      xs[lid] = xv;
      pc.x.v[base + j + lid] = xv;
    }
    memoryBarrierShared();
    barrier();

    // 3. x_B -= L_BS x_S. Column t = j+k holds rows t..l-1 (s-k entries), then the below rows.
    const uint pe = cp[s - 1u];
    const uint nb = pc.col_ptr.v[l] - pe - 1u;
    for (uint q = lid; q < nb; q += wg) {
      const uint r = pc.row_index.v[pe + 1u + q];
      double acc = 0.0;
      for (uint k = 0u; k < s; ++k) acc += pc.values.v[cp[k] + (s - k) + q] * xs[k];
      pc.x.v[base + r] -= acc;
    }
    // The next segment reads rows written here, and overwrites xs/cp read here.
    memoryBarrierBuffer();
    barrier();
  }
}
