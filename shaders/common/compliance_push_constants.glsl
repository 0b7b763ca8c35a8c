// Shared declarations of the compliance shaders (compliance_block_inverse.comp,
// compliance_forward_solve.comp, compliance_gram.comp).
// Mirrors isoneedle::gpu::detail::CompliancePushConstants in gpu/src/vulkan_compliance_backend.cpp:
// every array is reached through its buffer device address (GL_EXT_buffer_reference), so no buffer
// is bound through a descriptor and maxStorageBufferRange (128 MiB on lavapipe) does not limit L.
#extension GL_EXT_buffer_reference : require
#extension GL_EXT_shader_explicit_arithmetic_types_float64 : require

layout(buffer_reference, std430, buffer_reference_align = 4) readonly buffer UintArray { uint v[]; };
layout(buffer_reference, std430, buffer_reference_align = 8) readonly buffer DoubleArray { double v[]; };
// X is written and re-read by other invocations of the same workgroup between barriers: coherent.
layout(buffer_reference, std430, buffer_reference_align = 8) coherent buffer WorkDoubleArray { double v[]; };
layout(buffer_reference, std430, buffer_reference_align = 8) writeonly buffer OutDoubleArray { double v[]; };

layout(push_constant, std430) uniform CompliancePushConstants {
  UintArray col_ptr;        // n+1: CSC column starts of L (permuted ordering)
  UintArray row_index;      // nnz(L): row of each entry, diagonal first in each column
  DoubleArray values;       // nnz(L)
  DoubleArray diagonal;     // n: D of LDLᵀ, or ones for LLᵀ
  UintArray h_ptr;          // m+k+1: starts of the constraint columns of P [Hᵀ H_Oᵀ]
  UintArray h_index;        // permuted DOF of each entry of those columns
  DoubleArray h_value;      // value of each entry
  UintArray reach_ptr;      // m+k+1: starts of each column's elimination-tree reach
  UintArray reach;          // ascending (= topological) DOFs of each reach (Gram pass)
  UintArray seg_ptr;        // m+k+1: starts of each column's panel segments
  UintArray seg;            // (j, l, f, o) per segment: the reach nodes j..l-1 of the panel f..l-1
                            // whose diagonal-block inverses start at inv[o], ascending (solve);
                            // the block table (first, size, offset) in the block-inverse pass
  WorkDoubleArray x;        // n*(m+k): X = L⁻¹ P [Hᵀ H_Oᵀ], column-major
  OutDoubleArray result;    // (m+k)*m: [W; W_O], column-major
  WorkDoubleArray inv;      // inverses of the panels' diagonal blocks (compliance_block_inverse.comp)
  uint n;                   // DOFs
  uint m;                   // constraint rows of H
  uint num_columns;         // m + k (block-inverse pass: the block count)
  uint is_ldlt;             // 1: L has a unit diagonal and D is used; 0: LLᵀ, divide by L_jj
} pc;
