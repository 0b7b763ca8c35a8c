// Buffer types shared by the compliance shaders (compliance_partitioned_inverse.comp,
// compliance_scatter.comp, compliance_forward_solve.comp, compliance_gram.comp). Every array is
// reached through its buffer device address (GL_EXT_buffer_reference): no buffer is bound through a
// descriptor, so maxStorageBufferRange (128 MiB on lavapipe) does not limit L. Each shader declares
// its own push-constant block of addresses, mirrored by a struct in
// gpu/src/vulkan_compliance_backend.cpp (at most 128 bytes, the minimum every device offers).
#extension GL_EXT_buffer_reference : require
#extension GL_EXT_shader_explicit_arithmetic_types_float64 : require

layout(buffer_reference, std430, buffer_reference_align = 4) readonly buffer UintArray { uint v[]; };
layout(buffer_reference, std430, buffer_reference_align = 16) readonly buffer Uvec4Array { uvec4 v[]; };
layout(buffer_reference, std430, buffer_reference_align = 8) readonly buffer DoubleArray { double v[]; };
// Written and re-read by the same invocation only (no coherence needed).
layout(buffer_reference, std430, buffer_reference_align = 8) buffer RwDoubleArray { double v[]; };
// Written and re-read by other invocations of the same workgroup between barriers: coherent.
layout(buffer_reference, std430, buffer_reference_align = 8) coherent buffer WorkDoubleArray { double v[]; };
layout(buffer_reference, std430, buffer_reference_align = 8) writeonly buffer OutDoubleArray { double v[]; };
// Counters that workgroups of one dispatch raise and wait on (atomics only).
layout(buffer_reference, std430, buffer_reference_align = 4) coherent buffer CounterArray { uint v[]; };
