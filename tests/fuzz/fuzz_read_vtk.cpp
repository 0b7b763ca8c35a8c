// libFuzzer target: read_mesh_from_memory(..., MeshFormat::vtk); only InputError may escape the reader.
#include "fuzz_common.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  return fuzz_reader(data, size, isoneedle::host::MeshFormat::vtk);
}
