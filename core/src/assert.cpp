#include "isoneedle/core/assert.hpp"

namespace isoneedle::detail {

void contract_failed(const char* condition, const char* message, const char* file, int line) {
  throw ContractViolation(std::string(file) + ":" + std::to_string(line) + ": contract '" + condition +
                          "' violated: " + message);
}

}  // namespace isoneedle::detail
