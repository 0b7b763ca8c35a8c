#pragma once
// The asynchronous factor update of one object (FactorUpdateMode::async): a background thread
// refactorizes the system matrix off the step's critical path, the step solves with the newest
// finished factor; or (FactorUpdateMode::ahead) the thread factorizes the next step's matrix
// between steps. Private to the host library; docs/factorization.md "Asynchronous factor update".
#include <condition_variable>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "fork_guard.hpp"
#include "isoneedle/core/implicit_euler.hpp"
#include "isoneedle/core/sparse_factor.hpp"
#include "isoneedle/core/state.hpp"
#include "isoneedle/core/types.hpp"
#include "isoneedle/host/cholmod_factorization.hpp"
#include "isoneedle/host/factor_update.hpp"

namespace isoneedle::host {

/// Two factors of one symbolic analysis: `current` (read by the step: solves, the factor view
/// for the compliance backends) and `work` (written by the worker thread). A finished factor is
/// handed over by swapping the two under the mutex, so the step never reads a factor being
/// written. The matrix the worker factorizes is a copy of a step's A (values copied into a fixed
/// pattern, no allocation) or, matrix-free, assembled by the worker from a copy of a step's state.
///
/// free_motion() is called once per step, from one thread at a time.
class AsyncFactor {
public:
  /// options.mode must be async or ahead. Errors name the step, not the object (SimulatedObject adds it).
  AsyncFactor(CholmodOptions factor_options, FactorUpdateOptions options);
  ~AsyncFactor();  // stops and joins the worker (waits for a factorization in progress)
  AsyncFactor(const AsyncFactor&) = delete;
  AsyncFactor& operator=(const AsyncFactor&) = delete;

  /// One step: takes the newest factor due (FactorUpdateOptions::lag), hands `A` to the worker
  /// when the schedule says so, and solves A x = b (`#dofs`) by CG preconditioned with the factor
  /// (directly when the factor is of this very A). `A` must keep its pattern from step to step.
  /// Throws NumericalError naming the step whose matrix failed to factorize (in the worker or here).
  void free_motion(const SparseMatrix& A, const VectorX& b, VectorX& x, FactorUpdateReport& report);

  /// One matrix-free step (StaleSolve::direct; SystemSolver::begin_step): takes the newest factor
  /// due, hands a copy of `state` to the worker when the schedule says so — the worker assembles
  /// A from it (system.assemble_matrix()) and factorizes it — and returns the matrix the current
  /// factor is of. The first call assembles A here once, for the symbolic analysis. Solve with
  /// current() afterwards. Throws NumericalError as free_motion().
  /// `ahead`: begin_step() returns the matrix of `state` itself, factorized: the worker's, handed
  /// over by end_step() of the previous step, when `state` is the one it was handed (positions and
  /// orientations bit for bit), else assembled and factorized here.
  const MatrixAssembly& begin_step(const ImplicitEulerSystem& system, const ObjectState& state,
                                   FactorUpdateReport& report);
  /// `ahead`: the step ended at `state`; the worker assembles and factorizes A from a copy of it.
  /// Nothing for `async`.
  void end_step(const ImplicitEulerSystem& system, const ObjectState& state);

  /// The factor the current step uses, and its view (extracted by the worker, off the step).
  /// Require a free_motion() first.
  const CholmodFactorization& current() const { return m_current->factor; }
  const SparseFactor& current_view() const { return m_current->view; }

private:
  struct Slot {
    explicit Slot(CholmodOptions options) : factor(options) {}
    CholmodFactorization factor;
    SparseFactor view;
    MatrixAssembly matrix;  // the A this factor is of (and, matrix-free, its fixed columns)
    long step = -1;     // the step whose A this factor is of (−1: none)
    double work_ms = 0;  // worker: its time for this factor (assembly and factorization)
    std::string error;  // worker: why the factorization failed (empty: it did not)
  };

  void work();
  template <class Prepare>
  void advance(FactorUpdateReport& report, Prepare&& prepare);  // the schedule of one step
  void submit(long step);  // worker idle, its input prepared: hands it over
  double wait_and_take();  // worker in flight: waits, takes a newer factor; returns the worker's time for it (ms)
  void analyze_once(const SparseMatrix& A);       // first use: the symbolic analysis of both factors
  void refactorize_here(const SparseMatrix& A);   // degraded path: `current` from this step's A
  bool conjugate_gradients(const SparseMatrix& A, const VectorX& b, VectorX& x, FactorUpdateReport& report);
  const MatrixAssembly& begin_ahead_step(const ImplicitEulerSystem& system, const ObjectState& state,
                                         FactorUpdateReport& report);

  FactorUpdateOptions m_options;
  std::unique_ptr<Slot> m_current, m_work;
  // The worker's input, written by the step while the worker is idle: m_work->matrix.A (a copy of
  // a step's A), or the state to assemble A from (m_assemble_from non-null).
  const ImplicitEulerSystem* m_assemble_from = nullptr;
  ObjectState m_snapshot;
  long m_step = -1;      // index of the current step (0 for the first free_motion())
  long m_last_submit = -1;
  VectorX m_r, m_z, m_p, m_q;  // CG workspace, `#dofs`

  std::mutex m_mutex;
  // On the heap so that a forked child can leave them undestroyed (the parent's worker waits on
  // them; destroying a condition variable waits for its waiters).
  struct Signals {
    std::condition_variable wake, finished;
  };
  std::unique_ptr<Signals> m_signals = std::make_unique<Signals>();
  std::condition_variable& m_wake = m_signals->wake;
  std::condition_variable& m_finished = m_signals->finished;
  bool m_in_flight = false;  // a job was handed to the worker and not yet taken back
  bool m_done = false;       // ... and the worker has finished it
  bool m_stop = false;
  detail::ForkGuard m_fork;          // the worker exists only in the process that made it
  std::thread m_thread;      // last: started once everything above exists
};

}  // namespace isoneedle::host
