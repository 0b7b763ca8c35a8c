#version 460
// X_c = L⁻¹ P h_c for every constraint column c (rows of H, then of H_O): docs/design.md §5.1.
// Mirrors VulkanComplianceBackend::compute() (gpu/src/vulkan_compliance_backend.cpp), first dispatch.
//
// Panel (supernodal) column solve with inverted diagonal blocks. One workgroup per column c.
// The host splits L into panels: runs of consecutive columns f..l-1 with parent(t) = t+1 and nested
// patterns, i.e. column t holds the rows t..l-1 followed by the same "below" rows B (a supernode,
// Ng & Peyton 1993; Davis 2006 "Direct Methods for Sparse Linear Systems" §4.8), at most
// gl_WorkGroupSize.x columns wide, and each panel into diagonal blocks of 32 columns from f, whose
// inverses compliance_block_inverse.comp writes once per factor. The column's elimination-tree
// reach (Gilbert & Peierls 1988) is a list of segments (j, l, f, o): the nodes j..l-1 of the panel
// f..l-1 whose block inverses start at inv[o], ascending (a topological order: parent(t) > t).
// Per segment:
//   1. x_S (S = j..l-1) is loaded into shared memory, one invocation per row;
//   2. L_SS x_S = x_S block by block: x_blk = Inv_blk x_blk (one dot product per row, then a
//      barrier), then the block's columns update the segment's rows below the block (another);
//   3. x_B -= L_BS x_S: one dot product per below row (independent, coalesced over rows, no
//      atomics), then a buffer barrier before the next segment reads x.
// Why blocks: the solve is bound by the latency of each column's serial walk along its reach
// (barriers and global-memory round trips), not by the bytes of L. Substitution inside a panel
// would need a barrier per panel column; with the block inverses a segment needs about three
// barriers per block of 32 columns (docs/gpu.md "The algorithm"; timings: docs/BENCHMARKS.md "H100").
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
    const uint j = pc.seg.v[4u * g];
    const uint l = pc.seg.v[4u * g + 1u];
    const uint s = l - j;  // 1 ≤ s ≤ wg (host-checked)
    const bool own = lid < s;
    xs[lid] = own ? pc.x.v[base + j + lid] : 0.0;
    cp[lid] = own ? pc.col_ptr.v[j + lid] : 0u;
    memoryBarrierShared();
    barrier();

    // 2. L_SS x_S = x_S by blocks [b0, b1) of the panel, from the one holding j. Block t of the
    //    panel starts at f + 32 t, its inverse at ib = o + 1024 t (every earlier block is full),
    //    Inv(r, q) at ib + (q - b0) * bs + (r - b0); the reach covers it from a = max(j, b0).
    const uint f = pc.seg.v[4u * g + 2u];
    const uint o = pc.seg.v[4u * g + 3u];
    const uint r = j + lid;
    for (uint t = (j - f) / 32u; f + 32u * t < l; ++t) {
      const uint b0 = f + 32u * t;
      const uint b1 = min(b0 + 32u, l);
      const uint bs = b1 - b0;
      const uint a = max(j, b0);
      const uint ib = o + 1024u * t;
      const bool in_block = own && r >= a && r < b1;
      double y = 0.0;
      if (in_block)
        for (uint q = a; q <= r; ++q) y += pc.inv.v[ib + (q - b0) * bs + (r - b0)] * xs[q - j];
      memoryBarrierShared();
      barrier();
      if (in_block) xs[lid] = y;
      memoryBarrierShared();
      barrier();
      if (b1 < l) {  // uniform: the rows b1..l-1 of the segment take the block's columns
        if (own && r >= b1) {
          double acc = 0.0;
          for (uint q = a; q < b1; ++q) acc += pc.values.v[cp[q - j] + (r - q)] * xs[q - j];
          xs[lid] -= acc;
        }
        memoryBarrierShared();
        barrier();
      }
    }
    if (own) pc.x.v[base + r] = xs[lid];
    memoryBarrierShared();
    barrier();

    // 3. x_B -= L_BS x_S. Column t = j+k holds rows t..l-1 (s-k entries), then the below rows.
    const uint pe = cp[s - 1u];
    const uint nb = pc.col_ptr.v[l] - pe - 1u;
    for (uint q = lid; q < nb; q += wg) {
      const uint row = pc.row_index.v[pe + 1u + q];
      double acc = 0.0;
      for (uint k = 0u; k < s; ++k) acc += pc.values.v[cp[k] + (s - k) + q] * xs[k];
      pc.x.v[base + row] -= acc;
    }
    // The next segment reads rows written here, and overwrites xs/cp read here.
    memoryBarrierBuffer();
    barrier();
  }
}
