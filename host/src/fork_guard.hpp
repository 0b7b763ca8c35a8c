#pragma once
// Which process made an object that owns threads (private to the host library). Threads do not
// survive fork(): in a child only the forking thread exists, so a pool or a background
// factorization made before the fork must neither be used there (its workers would never answer)
// nor wait for its threads when destroyed. docs/api.md "Thread safety".
namespace isoneedle::host::detail {

class ForkGuard {
public:
  ForkGuard();
  /// True in a process forked after this guard was made.
  bool forked() const;
  /// Throws ContractViolation naming `what` when forked(): a clear error instead of a hang.
  void check(const char* what) const;

private:
  unsigned m_generation;
};

}  // namespace isoneedle::host::detail
