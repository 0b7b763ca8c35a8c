#version 460
// W = Xᵀ D⁻¹ X (m by m) and W_O = X_Oᵀ D⁻¹ X (k by m): docs/design.md §5.1, paper eq. (2) and §III-C.
// Mirrors VulkanComplianceBackend::compute() (gpu/src/vulkan_compliance_backend.cpp), the last dispatch.
// One workgroup per output entry (r, c) of the stacked (m+k) by m matrix [W; W_O]
// (dispatch (m+k) × m). X column a is zero outside reach(a), so the dot product runs over the
// shorter of the two reaches, strided over the invocations, then a fixed-order tree reduction in
// shared memory (deterministic). W is symmetric: the workgroup with r <= c writes both W(r,c)
// and W(c,r) (bitwise symmetric result); workgroups with r > c exit at once.
#extension GL_GOOGLE_include_directive : require
#include "compliance_buffers.glsl"

layout(local_size_x_id = 0, local_size_y = 1, local_size_z = 1) in;  // size: specialization constant 0

layout(push_constant, std430) uniform GramPush {
  UintArray reach_ptr;      // m+k+1: starts of each column's elimination-tree reach
  UintArray reach;          // the DOFs of each reach (X column a is zero outside reach(a))
  DoubleArray x;            // n*(m+k): X = L⁻¹ P [Hᵀ H_Oᵀ], column-major
  DoubleArray diagonal;     // n: D of LDLᵀ, or ones for LLᵀ
  OutDoubleArray result;    // (m+k)*m: [W; W_O], column-major
  uint n;                   // DOFs
  uint m;                   // constraint rows of H
  uint num_columns;         // m + k
} pc;

shared double partial[gl_WorkGroupSize.x];

void main() {
  const uint r = gl_WorkGroupID.x;
  const uint c = gl_WorkGroupID.y;
  const uint rows = pc.num_columns;
  if (r >= rows || c >= pc.m) return;
  if (r < pc.m && r > c) return;  // lower triangle of W: written by its mirror (uniform exit)
  const uint lid = gl_LocalInvocationID.x;
  const uint wg = gl_WorkGroupSize.x;

  uint a = r;
  uint b = c;
  if (pc.reach_ptr.v[c + 1] - pc.reach_ptr.v[c] < pc.reach_ptr.v[r + 1] - pc.reach_ptr.v[r]) {
    a = c;
    b = r;
  }
  const uint ea = pc.reach_ptr.v[a + 1];
  const uint base_a = a * pc.n;
  const uint base_b = b * pc.n;
  double s = 0.0;
  for (uint t = pc.reach_ptr.v[a] + lid; t < ea; t += wg) {
    const uint i = pc.reach.v[t];
    s += pc.x.v[base_a + i] * pc.x.v[base_b + i] / pc.diagonal.v[i];
  }
  partial[lid] = s;
  memoryBarrierShared();
  barrier();
  for (uint stride = 1u; stride < wg; stride <<= 1u) {
    if ((lid & (2u * stride - 1u)) == 0u && lid + stride < wg) partial[lid] += partial[lid + stride];
    memoryBarrierShared();
    barrier();
  }
  if (lid == 0u) {
    const double w = partial[0];
    pc.result.v[r + rows * c] = w;
    if (r < pc.m && r != c) pc.result.v[c + rows * r] = w;
  }
}
