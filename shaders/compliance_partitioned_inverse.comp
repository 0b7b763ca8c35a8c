#version 460
// The partitioned inverse of L's panels, once per new factor (before the level-scheduled solve of
// compliance_forward_solve.comp): docs/gpu.md "The algorithm". Mirrors VulkanComplianceBackend's
// first compute pass after set_factor() (gpu/src/vulkan_compliance_backend.cpp).
//
// A panel f..l-1 (s = l - f columns, a supernode slice) stores column f+t as the rows f+t..l-1
// followed by the panel's below rows B, so its local row r (0 ≤ r < s: the diagonal block, s ≤ r:
// below row r - s) of column t sits at col_ptr[f+t] + (r - t). This pass writes, into the same
// positions of `q`,
//     Q = [I; L_BS] L_SS⁻¹   (s + |B| by s; the top block is lower triangular),
// so that the solve needs no substitution: x_S = Q_top y_S, y_B -= Q_bottom y_S (docs/gpu.md).
// Row r of Q solves q_r L_SS = e_r (r < s) or the row r of L_BS (r ≥ s), by substitution from the
// last column: q_r[t] = (rhs[t] - Σ_{k>t} q_r[k] L(k, t)) / L(t, t) (unit diagonal for LDLᵀ).
// One invocation per row; the rows are independent, so no barrier is needed after the column
// pointers are loaded. An invocation re-reads only the entries it wrote itself.
//
// The table (f, s, row_begin, row_end) cuts each panel's s + |B| rows into runs of at most the
// workgroup size; workgroups stride over it.
#extension GL_GOOGLE_include_directive : require
#include "compliance_buffers.glsl"

layout(local_size_x_id = 0, local_size_y = 1, local_size_z = 1) in;  // ≥ the widest panel (host-set)

layout(push_constant, std430) uniform PartitionedInversePush {
  UintArray col_ptr;        // n+1: CSC column starts of L (permuted ordering)
  DoubleArray values;       // nnz(L)
  RwDoubleArray q;          // nnz(L): Q in L's positions (written here)
  Uvec4Array table;         // (f, s, row_begin, row_end) per run of panel rows
  uint count;               // entries of the table
  uint is_ldlt;             // 1: L has a unit diagonal; 0: LLᵀ, divide by L_tt
} pc;

shared uint cps[gl_WorkGroupSize.x];  // col_ptr of the panel's columns

void main() {
  const uint lid = gl_LocalInvocationID.x;
  const bool llt = pc.is_ldlt == 0u;
  for (uint e = gl_WorkGroupID.x; e < pc.count; e += gl_NumWorkGroups.x) {  // uniform loop
    const uvec4 run = pc.table.v[e];
    const uint f = run.x, s = run.y;
    if (lid < s) cps[lid] = pc.col_ptr.v[f + lid];
    memoryBarrierShared();
    barrier();
    const uint r = run.z + lid;
    if (r < run.w) {
      const uint last = min(r, s - 1u);  // q_r[t] = 0 for t > r in the diagonal block
      for (uint t = last + 1u; t-- > 0u;) {
        double acc = r < s ? (r == t ? 1.0 : 0.0) : pc.values.v[cps[t] + (r - t)];
        for (uint k = t + 1u; k <= last; ++k) acc -= pc.q.v[cps[k] + (r - k)] * pc.values.v[cps[t] + (k - t)];
        pc.q.v[cps[t] + (r - t)] = llt ? acc / pc.values.v[cps[t]] : acc;
      }
    }
    barrier();  // cps is reloaded for the next run
  }
}
