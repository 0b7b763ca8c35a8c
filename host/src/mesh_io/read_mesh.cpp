// Dispatch of the mesh readers by extension, and loading a file into memory.
#include <algorithm>
#include <cctype>

#include "../input_file.hpp"
#include "isoneedle/host/mesh_reader.hpp"
#include "read_cursor.hpp"

namespace isoneedle::host {
namespace {

Mesh read_file(const std::filesystem::path& file, MeshFormat format, MeshReadInfo* info) {
  // A regular file of at most max_mesh_file_bytes (ISONEEDLE_MAX_INPUT_BYTES), checked before it is opened.
  const std::string bytes = detail::read_input_file(file, "mesh file", max_mesh_file_bytes);
  return read_mesh_from_memory(bytes, format, file.string(), info);
}

}  // namespace

MeshFormat mesh_format_from_extension(const std::filesystem::path& file) {
  std::string ext = file.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  if (ext == ".msh") return MeshFormat::msh;
  if (ext == ".vtk") return MeshFormat::vtk;
  if (ext == ".vtu") return MeshFormat::vtu;
  if (ext == ".obj") return MeshFormat::obj;
  if (ext == ".stl") return MeshFormat::stl;
  throw InputError(file.string(), "unknown mesh file extension '" + file.extension().string() +
                                      "': expected .msh, .vtk, .vtu, .obj or .stl");
}

Mesh read_mesh(const std::filesystem::path& file, MeshReadInfo* info) {
  return read_file(file, mesh_format_from_extension(file), info);
}
Mesh read_msh(const std::filesystem::path& file, MeshReadInfo* info) { return read_file(file, MeshFormat::msh, info); }
Mesh read_vtk(const std::filesystem::path& file, MeshReadInfo* info) { return read_file(file, MeshFormat::vtk, info); }
Mesh read_vtu(const std::filesystem::path& file, MeshReadInfo* info) { return read_file(file, MeshFormat::vtu, info); }
Mesh read_obj(const std::filesystem::path& file, MeshReadInfo* info) { return read_file(file, MeshFormat::obj, info); }

Mesh read_mesh_from_memory(std::string_view bytes, MeshFormat format, std::string name, MeshReadInfo* info) {
  MeshReadInfo local;
  MeshReadInfo& sink = info != nullptr ? *info : local;
  sink = MeshReadInfo{};
  switch (format) {
    case MeshFormat::msh: return detail::parse_msh(bytes, name, sink);
    case MeshFormat::vtk: return detail::parse_vtk(bytes, name, sink);
    case MeshFormat::vtu: return detail::parse_vtu(bytes, name, sink);
    case MeshFormat::obj: return detail::parse_obj(bytes, name, sink);
    case MeshFormat::stl: return detail::parse_stl(bytes, name, sink);
  }
  throw InputError(name, "unknown mesh format");
}

}  // namespace isoneedle::host
