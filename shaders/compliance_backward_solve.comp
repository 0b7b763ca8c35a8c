#version 460
// w = L⁻ᵀ z and dx = Pᵀ w, one level of the correction's backward solve (docs/gpu.md "The
// correction on the resident factor"). Mirrors VulkanComplianceBackend::correction()
// (gpu/src/vulkan_compliance_backend.cpp): one dispatch per level of the tree of ALL panels,
// from the root down (the result is dense), after compliance_correction_rhs.comp.
//
// With Q = [I; L_BS] L_SS⁻¹ of each panel (compliance_partitioned_inverse.comp), Lᵀ w = z gives
// per panel S, once its ancestors' w_B are final,
//     w_S = L_SS⁻ᵀ (z_S - L_BSᵀ w_B) = Q_topᵀ z_S - Q_bottomᵀ w_B,
// i.e. w(f+t) = Σ_{t ≤ r < s} Q(r, t) z(f+r) - Σ_{r ≥ s} Q(r, t) w(row r): column t of Q, stored
// contiguously at col_ptr[f+t] + (r - t), dotted with (z_S; -w_B). Workgroup = panel of the level,
// invocation = panel column; panels of one level read only finished rows and write their own.
#extension GL_GOOGLE_include_directive : require
#include "compliance_buffers.glsl"

layout(local_size_x_id = 0, local_size_y = 1, local_size_z = 1) in;  // ≥ the widest panel (host-set)

layout(push_constant, std430) uniform BackwardSolvePush {
  UintArray col_ptr;        // n+1: CSC column starts of L (permuted ordering)
  UintArray row_index;      // nnz(L)
  DoubleArray q;            // nnz(L): the panels' partitioned inverse Q, in L's positions
  Uvec4Array panels;        // (f, s, -, -) per panel, level by level from the root
  UintArray perm;           // n: (P v)_k = v[perm[k]]
  DoubleArray z;            // n: D⁻¹ X λ
  RwDoubleArray w;          // n: L⁻ᵀ z, level by level (read in later dispatches only)
  OutDoubleArray dx;        // n: Pᵀ w, the correction in the object's DOFs
  uint panel_base;          // first panel of this level
} pc;

void main() {
  const uvec4 panel = pc.panels.v[pc.panel_base + gl_WorkGroupID.x];
  const uint f = panel.x, s = panel.y;
  const uint t = gl_LocalInvocationID.x;
  if (t >= s) return;
  const uint base = pc.col_ptr.v[f + t];
  const uint rows = pc.col_ptr.v[f + 1u] - pc.col_ptr.v[f];  // s + |B|: column f's rows
  const uint first = pc.col_ptr.v[f];
  double acc = 0.0;
  for (uint r = t; r < s; ++r) acc += pc.q.v[base + (r - t)] * pc.z.v[f + r];
  for (uint r = s; r < rows; ++r) acc -= pc.q.v[base + (r - t)] * pc.w.v[pc.row_index.v[first + r]];
  pc.w.v[f + t] = acc;
  pc.dx.v[pc.perm.v[f + t]] = acc;
}
