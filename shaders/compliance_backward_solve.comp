#version 460
// w = L⁻ᵀ z and dx = Pᵀ w, one level of the correction's backward solve (docs/gpu.md "The
// correction on the resident factor"). Mirrors VulkanComplianceBackend::device_correction()
// (gpu/src/compliance_recorder.cpp, record_correction): one dispatch per level of the tree of ALL
// panels, from the root down (the result is dense), after compliance_correction_rhs.comp.
//
// With Q = [I; L_BS] L_SS⁻¹ of each panel (compliance_partitioned_inverse.comp), Lᵀ w = z gives
// per panel S, once its ancestors' w_B are final,
//     w_S = L_SS⁻ᵀ (z_S - L_BSᵀ w_B) = Q_topᵀ z_S - Q_bottomᵀ w_B,
// i.e. w(f+t) = Σ_{r ≥ t} Q(r, t) v(r) with v = (z_S; -w_B): column t of Q, stored contiguously at
// col_ptr[f+t] + (r - t), dotted with v. Every column is independent of the others of its panel.
//
// A workgroup is a block of COLUMNS columns of one panel (the host cuts each panel into blocks);
// LANES invocations share a column: lane p takes rows r ≡ t + p (mod LANES), so the LANES lanes read
// Q coalesced and a column's serial chain is its rows / LANES, then the lanes' sums are added in
// a fixed tree order through shared memory (deterministic). Panels of one level read only rows
// that earlier levels finished and write their own.
#extension GL_GOOGLE_include_directive : require
#include "compliance_buffers.glsl"

layout(local_size_x_id = 0, local_size_y = 1, local_size_z = 1) in;  // COLUMNS × LANES (host-set)
layout(constant_id = 1) const uint LANES = 32;  // invocations per column, a power of two (host-set)
const uint COLUMNS = gl_WorkGroupSize.x / LANES;

layout(push_constant, std430) uniform BackwardSolvePush {
  UintArray col_ptr;        // n+1: CSC column starts of L (permuted ordering)
  UintArray row_index;      // nnz(L)
  DoubleArray q;            // nnz(L): the panels' partitioned inverse Q, in L's positions
  Uvec4Array blocks;        // (f, s, c0, c1) per block: columns c0..c1-1 of panel f..f+s-1, level by level
  UintArray perm;           // n: (P v)_k = v[perm[k]]
  DoubleArray z;            // n: D⁻¹ X λ
  RwDoubleArray w;          // n: L⁻ᵀ z, level by level (read in later dispatches only)
  OutDoubleArray dx;        // n: Pᵀ w, the correction in the object's DOFs
  uint block_base;          // first block of this level
} pc;

shared double sums[gl_WorkGroupSize.x];

void main() {
  const uvec4 block = pc.blocks.v[pc.block_base + gl_WorkGroupID.x];
  const uint f = block.x, s = block.y;
  const uint me = gl_LocalInvocationID.x;
  const uint lane = me % LANES;
  const uint t = block.z + me / LANES;  // this invocation's column of the panel
  const bool mine = t < block.w;
  double acc = 0.0;
  if (mine) {
    const uint first = pc.col_ptr.v[f];
    const uint rows = pc.col_ptr.v[f + 1u] - first;  // s + |B|: column f's rows
    const uint base = pc.col_ptr.v[f + t] - t;       // Q(r, t) at base + r
    for (uint r = t + lane; r < rows; r += LANES) {
      const double v = r < s ? pc.z.v[f + r] : -pc.w.v[pc.row_index.v[first + r]];
      acc += pc.q.v[base + r] * v;
    }
  }
  sums[me] = acc;
  barrier();
  for (uint step = LANES / 2u; step > 0u; step >>= 1u) {
    if (lane < step) sums[me] += sums[me + step];
    barrier();
  }
  if (mine && lane == 0u) {
    const double wt = sums[me];
    pc.w.v[f + t] = wt;
    pc.dx.v[pc.perm.v[f + t]] = wt;
  }
}
