#version 460
// Y = P [Hᵀ H_Oᵀ] on the rows the solve touches, before the level-scheduled solve of
// compliance_forward_solve.comp: docs/gpu.md "The algorithm". Mirrors VulkanComplianceBackend's
// pass recorded before the solve levels (gpu/src/vulkan_compliance_backend.cpp).
// Workgroup c = column c of Y and X (n by m+k, column-major): zero both on the rows of the active
// panels (the union of all columns' elimination-tree reaches, whole panels), then scatter the
// entries of P h_c into Y (distinct DOFs per column, all inside the active rows). Rows outside the
// active panels are never read. X is zeroed because the solve skips a panel for the column chunks
// that do not reach it, while the Gram pass reads X(i, b) along the reach of another column.
#extension GL_GOOGLE_include_directive : require
#include "compliance_buffers.glsl"

layout(local_size_x_id = 0, local_size_y = 1, local_size_z = 1) in;  // size: specialization constant 0

layout(push_constant, std430) uniform ScatterPush {
  UintArray h_ptr;          // m+k+1: starts of the constraint columns of P [Hᵀ H_Oᵀ]
  UintArray h_index;        // permuted DOF of each entry of those columns
  DoubleArray h_value;      // value of each entry
  UintArray active_rows;    // the rows of the active panels
  WorkDoubleArray y;        // n*(m+k), column-major
  OutDoubleArray x;         // n*(m+k), column-major
  uint n;                   // DOFs
  uint num_columns;         // m + k
  uint active_row_count;    // entries of active_rows
} pc;

void main() {
  const uint c = gl_WorkGroupID.x;  // uniform in the workgroup: early exit keeps barriers uniform
  if (c >= pc.num_columns) return;
  const uint lid = gl_LocalInvocationID.x;
  const uint wg = gl_WorkGroupSize.x;
  const uint base = c * pc.n;
  for (uint i = lid; i < pc.active_row_count; i += wg) {
    const uint row = base + pc.active_rows.v[i];
    pc.y.v[row] = 0.0;
    pc.x.v[row] = 0.0;
  }
  memoryBarrierBuffer();
  barrier();
  for (uint p = pc.h_ptr.v[c] + lid; p < pc.h_ptr.v[c + 1]; p += wg) pc.y.v[base + pc.h_index.v[p]] = pc.h_value.v[p];
}
