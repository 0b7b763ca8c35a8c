#version 460
// z = D⁻¹ X λ on the active rows, the right-hand side of the correction's backward solve
// (compliance_backward_solve.comp): A⁻¹ Hᵀ λ = Pᵀ L⁻ᵀ D⁻¹ X λ with X = L⁻¹ P Hᵀ the forward solve of
// the last compute() (docs/gpu.md "The correction on the resident factor"). Mirrors
// VulkanComplianceBackend::correction() (gpu/src/vulkan_compliance_backend.cpp), first dispatch;
// z is zero elsewhere (filled before), since X is zero outside the active rows.
// One invocation per active row: the sum over the m columns of H, coalesced over rows.
#extension GL_GOOGLE_include_directive : require
#include "compliance_buffers.glsl"

layout(local_size_x_id = 0, local_size_y = 1, local_size_z = 1) in;  // size: specialization constant 0

layout(push_constant, std430) uniform CorrectionRhsPush {
  UintArray active_rows;    // the rows of the active panels
  DoubleArray x;            // n*(m+k), column-major: X of the last compute()
  DoubleArray diagonal;     // n: D of LDLᵀ, or ones for LLᵀ
  DoubleArray lambda;       // m
  OutDoubleArray z;         // n
  uint n;                   // DOFs
  uint m;                   // constraint rows of H (the first m columns of X)
  uint active_row_count;    // entries of active_rows
} pc;

void main() {
  const uint k = gl_GlobalInvocationID.x;
  if (k >= pc.active_row_count) return;
  const uint i = pc.active_rows.v[k];
  double acc = 0.0;
  for (uint c = 0u; c < pc.m; ++c) acc += pc.x.v[c * pc.n + i] * pc.lambda.v[c];
  pc.z.v[i] = acc / pc.diagonal.v[i];
}
