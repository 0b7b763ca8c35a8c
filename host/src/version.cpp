#include "isoneedle/host/version.hpp"

namespace isoneedle::host {
const char* version() { return ISONEEDLE_VERSION_STRING; }
}  // namespace isoneedle::host
