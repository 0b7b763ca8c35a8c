#pragma once
/// Inline execution of CHOLMOD's OpenMP parallel regions (internal to the host library;
/// docs/factorization.md "CHOLMOD's OpenMP teams").
///
/// Debian's CHOLMOD opens an `omp parallel` region with a team of a fixed number of threads for
/// the supernodes of its supernodal numeric factorization; OMP_NUM_THREADS does not apply. Each
/// region costs a team start, a barrier (a futex system call, even for one thread) and, in libgomp,
/// heap allocations — on the small supernodes of a needle-insertion mesh this costs more than the
/// arithmetic. The host library defines the libgomp entry point GOMP_parallel itself: while an
/// InlineOpenMPScope is alive on the calling thread, a region runs its body once, on that thread,
/// as a team of one (omp_get_num_threads() = 1 outside a team, so every loop covers its whole
/// range); at any other time the call goes to libgomp unchanged.
namespace isoneedle::host::detail {

/// While alive, OpenMP parallel regions entered on this thread run inline.
class InlineOpenMPScope {
public:
  InlineOpenMPScope();
  ~InlineOpenMPScope();
  InlineOpenMPScope(const InlineOpenMPScope&) = delete;
  InlineOpenMPScope& operator=(const InlineOpenMPScope&) = delete;
  /// How many regions ran inline since this scope began.
  int inlined_regions() const;

private:
  int m_start;
  bool m_outer;
};

}  // namespace isoneedle::host::detail
