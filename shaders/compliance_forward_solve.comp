#version 460
// X_c = L⁻¹ P h_c for every constraint column c (rows of H, then of H_O): DESIGN.md §5.
// Mirrors VulkanComplianceBackend::compute() (gpu/src/vulkan_compliance_backend.cpp), first dispatch.
// One workgroup per column. The column-oriented sparse triangular solve visits only the column's
// elimination-tree reach (Gilbert & Peierls 1988; Davis 2006 "Direct Methods for Sparse Linear
// Systems" §3.2), in ascending order, which is a topological order because parent(j) > j.
// Inside a reach node j the off-diagonal updates x_r -= L_rj x_j touch distinct rows r, so the
// workgroup's invocations share them without atomics; a barrier separates consecutive nodes.
#extension GL_GOOGLE_include_directive : require
#include "compliance_push_constants.glsl"

layout(local_size_x_id = 0, local_size_y = 1, local_size_z = 1) in;  // size: specialization constant 0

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

  const uint rb = pc.reach_ptr.v[c];
  const uint re = pc.reach_ptr.v[c + 1];
  for (uint t = rb; t < re; ++t) {
    const uint j = pc.reach.v[t];
    const uint pb = pc.col_ptr.v[j];
    const uint pe = pc.col_ptr.v[j + 1];
    double xj = pc.x.v[base + j];
    if (pc.is_ldlt == 0u) xj /= pc.values.v[pb];
    for (uint p = pb + 1u + lid; p < pe; p += wg) {
      pc.x.v[base + pc.row_index.v[p]] -= pc.values.v[p] * xj;
    }
    // Every invocation has read x_j and finished its updates before anyone reads node t+1.
    memoryBarrierBuffer();
    barrier();
    if (pc.is_ldlt == 0u && lid == 0u) pc.x.v[base + j] = xj;  // x_j is read again only by the Gram pass
  }
}
