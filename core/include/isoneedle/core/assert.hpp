#pragma once
/// Contract checks for programmer errors (sizes, call order). Active in debug builds and
/// whenever ISONEEDLE_ENABLE_ASSERTS is set (the default CMake option). A failed check throws
/// isoneedle::ContractViolation: the library never calls abort().
#include <stdexcept>
#include <string>

namespace isoneedle {

/// A violated precondition: a bug in the caller, not bad input.
class ContractViolation : public std::logic_error {
public:
  using std::logic_error::logic_error;
};

namespace detail {
[[noreturn]] void contract_failed(const char* condition, const char* message, const char* file, int line);
}  // namespace detail

}  // namespace isoneedle

#if defined(ISONEEDLE_ENABLE_ASSERTS) || !defined(NDEBUG)
#define ISONEEDLE_ASSERT(cond, msg)                                                  \
  do {                                                                               \
    if (!(cond)) ::isoneedle::detail::contract_failed(#cond, (msg), __FILE__, __LINE__); \
  } while (false)
#else
#define ISONEEDLE_ASSERT(cond, msg) \
  do {                              \
  } while (false)
#endif
