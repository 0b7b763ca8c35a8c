#pragma once
// Shared body of the reader fuzzers: any input must either parse into a structurally valid mesh or
// throw isoneedle::InputError; any other exception or a sanitizer report is a bug.
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "isoneedle/core/error.hpp"
#include "isoneedle/core/mesh_check.hpp"
#include "isoneedle/host/mesh_reader.hpp"

inline int fuzz_reader(const std::uint8_t* data, std::size_t size, isoneedle::host::MeshFormat format) {
  const std::string_view bytes(reinterpret_cast<const char*>(data), size);
  try {
    const isoneedle::Mesh mesh = isoneedle::host::read_mesh_from_memory(bytes, format, "fuzz");
    // A mesh that came back must satisfy what the readers promise.
    if (!isoneedle::check_mesh_structure(mesh).ok()) __builtin_trap();
    // The checks must not crash on whatever a reader accepts.
    (void)isoneedle::check_surface(mesh.vertices, mesh.triangles);
    if (mesh.tetrahedra.rows() > 0) (void)isoneedle::check_tetrahedra(mesh);
  } catch (const isoneedle::InputError&) {
  }
  return 0;
}
