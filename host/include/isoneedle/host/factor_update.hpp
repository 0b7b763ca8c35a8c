#pragma once
/// How an object's factor of A follows the changing system matrix: refactorized on the step's
/// critical path every step (`sync`), or continuously by a background worker while the step uses
/// the most recent finished factor (`async`). docs/factorization.md "Asynchronous factor update".

#include "isoneedle/core/system_solver.hpp"

namespace isoneedle::host {

enum class FactorUpdateMode {
  /// Every step: numeric factorization of this step's A, then dx_free = A⁻¹ b (direct).
  sync,
  /// A worker thread factorizes the assembled A off the critical path; the step solves its free
  /// motion with the newest finished factor L_k (StaleSolve), and W, W_O and the correction use
  /// that same L_k (after Courtecuisse et al. 2010, as SOFA's AsyncSparseLDLSolver).
  async,
  /// The factor of this very step's A, made between steps: when a step ends, a worker thread
  /// assembles A from the state it ended at and factorizes it, and the next step takes that
  /// factor if its state is still that one, bit for bit (else it assembles and factorizes A
  /// itself, as `sync`). The results are `sync`'s (b is assembled matrix-free, equal to rounding);
  /// the factorization leaves the step whenever the caller has time between steps (a 50 Hz
  /// loop) or other objects to step meanwhile. Under `async` the skin uses it (its factor must
  /// be fresh: docs/factorization.md).
  ahead,
};

/// How an `async` step solves its free motion A dx_free = b with a factor L_k of an older A_k.
enum class StaleSolve {
  /// dx_free = A_k⁻¹ b: one solve, as SOFA's AsyncSparseLDLSolver; with b of the current state
  /// this is a modified Newton step (the tangent k steps old), not the backward-Euler step of A.
  direct,
  /// Conjugate gradients on the current A, preconditioned with L_k, to cg_tolerance: the
  /// backward-Euler step of A, at the cost of one solve with L_k and one product with A per
  /// iteration. Measured less accurate than `direct` against `sync` (the free motion of A, the
  /// constraint response of A_k) and slower: docs/BENCHMARKS.md "The real-time step".
  cg,
};

/// Options of an object's factor update: the scenario field "factor_update", a mode string or the
/// object {"mode", "lag", "solve", "cg_tolerance", "cg_max_iterations"} whose keys are these
/// fields (docs/scenario.md); CLI --factor-update sets the mode.
struct FactorUpdateOptions {
  FactorUpdateMode mode = FactorUpdateMode::sync;
  /// `async` only. −1: the step takes the newest factor the worker has finished and hands it the
  /// current A whenever it is idle: the factor age adapts to the machine, results depend on timing.
  /// k ≥ 0: a deterministic schedule: a factorization of the step-s matrix is started every
  /// max(k, 1) steps and used from step s + k on (the step waits for it if the worker is late), so
  /// the factor age cycles through k … 2k−1 (0 = a fresh factor every step) and the run is
  /// reproducible bit for bit.
  int lag = -1;
  /// `async` only: how the free motion uses a stale factor.
  StaleSolve solve = StaleSolve::direct;
  /// `async` with StaleSolve::cg: the preconditioned CG stops at ‖b − A x‖ ≤ tolerance · ‖b‖ ...
  double cg_tolerance = 1e-10;
  /// ... or after this many iterations; the step then refactorizes A on its own thread (a degraded
  /// step) and solves directly.
  int cg_max_iterations = 50;
};

/// The report of a step's factor update (core/system_solver.hpp).
using isoneedle::FactorUpdateReport;


/// "sync" / "async" / "ahead".
const char* to_string(FactorUpdateMode mode);
/// "direct" / "cg".
const char* to_string(StaleSolve solve);

}  // namespace isoneedle::host
