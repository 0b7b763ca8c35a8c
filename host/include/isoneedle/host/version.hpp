#pragma once
/// Library version, from the CMake project version.
namespace isoneedle::host {
/// "MAJOR.MINOR.PATCH".
const char* version();
}  // namespace isoneedle::host
