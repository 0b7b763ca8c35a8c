#version 460
// W = Xᵀ D⁻¹ X (m by m) and W_O = X_Oᵀ D⁻¹ X (k by m): DESIGN.md §5, paper eq. (2) and §III-C.
// Mirrors VulkanComplianceBackend::compute() (gpu/src/vulkan_compliance_backend.cpp), second dispatch.
// One invocation per output entry (r, c) of the stacked (m+k) by m matrix [W; W_O]. X column a is
// zero outside reach(a), so the dot product runs over the shorter of the two reaches. W is
// symmetric: the invocation with r <= c writes both W(r,c) and W(c,r) (bitwise symmetric result).
#extension GL_GOOGLE_include_directive : require
#include "compliance_push_constants.glsl"

layout(local_size_x_id = 0, local_size_y = 1, local_size_z = 1) in;  // size: specialization constant 0

void main() {
  const uint id = gl_GlobalInvocationID.x;
  const uint rows = pc.num_columns;
  if (id >= rows * pc.m) return;
  const uint r = id % rows;
  const uint c = id / rows;
  if (r < pc.m && r > c) return;  // lower triangle of W: written by its mirror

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
  for (uint t = pc.reach_ptr.v[a]; t < ea; ++t) {
    const uint i = pc.reach.v[t];
    s += pc.x.v[base_a + i] * pc.x.v[base_b + i] / pc.diagonal.v[i];
  }
  pc.result.v[r + rows * c] = s;
  if (r < pc.m && r != c) pc.result.v[c + rows * r] = s;
}
