#include "async_factor.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <exception>
#include <utility>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle::host {
namespace {
using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }
}  // namespace

AsyncFactor::AsyncFactor(CholmodOptions factor_options, FactorUpdateOptions options)
    : m_options(options),
      m_current(std::make_unique<Slot>(factor_options)),
      m_work(std::make_unique<Slot>(factor_options)) {
  ISONEEDLE_ASSERT(options.mode == FactorUpdateMode::async || options.mode == FactorUpdateMode::ahead,
                   "AsyncFactor needs FactorUpdateMode::async or ahead");
  ISONEEDLE_ASSERT(options.lag >= -1 && options.cg_max_iterations >= 0 && options.cg_tolerance > 0,
                   "AsyncFactor: lag ≥ −1, cg_max_iterations ≥ 0, cg_tolerance > 0");
  m_thread = std::thread([this] { work(); });
}

AsyncFactor::~AsyncFactor() {
  if (m_fork.forked()) {  // the worker stayed in the parent (and may hold the mutex there)
    m_thread.detach();
    (void)m_signals.release();  // see Signals
    return;
  }
  {
    std::lock_guard lock(m_mutex);
    m_stop = true;
  }
  m_wake.notify_all();
  m_thread.join();
}

void AsyncFactor::work() {
  std::unique_lock lock(m_mutex);
  for (;;) {
    m_wake.wait(lock, [this] { return m_stop || (m_in_flight && !m_done); });
    if (m_stop) return;
    lock.unlock();
    // Between submit() and the hand-back, only this thread touches m_work and m_input.
    Slot& w = *m_work;
    w.error.clear();
    const auto t0 = Clock::now();
    try {
      if (m_assemble_from != nullptr) m_assemble_from->assemble_matrix(m_snapshot, w.matrix);
      const FactorStatus status = w.factor.try_factorize(w.matrix.A);
      if (status.ok) w.factor.factor_view(w.view);
      else
        w.error = "matrix is not positive definite: non-positive pivot at column " +
                  std::to_string(status.failed_column_of_A) + " of A";
    } catch (const std::exception& e) {
      w.error = e.what();
    }
    w.work_ms = ms_since(t0);
    lock.lock();
    m_done = true;
    m_finished.notify_all();
  }
}

void AsyncFactor::submit(long step) {
  m_work->step = step;
  m_last_submit = step;
  {
    std::lock_guard lock(m_mutex);
    m_in_flight = true;
    m_done = false;
  }
  m_wake.notify_all();
}

double AsyncFactor::wait_and_take() {
  {
    std::unique_lock lock(m_mutex);
    m_finished.wait(lock, [this] { return m_done; });
    m_in_flight = false;
    m_done = false;
  }
  if (!m_work->error.empty())
    throw NumericalError("the background factorization of the system matrix of step " +
                         std::to_string(m_work->step + 1) + " failed: " + m_work->error);
  const double work_ms = m_work->work_ms;
  if (m_work->step > m_current->step) std::swap(m_current, m_work);
  return work_ms;
}

void AsyncFactor::analyze_once(const SparseMatrix& A) {
  if (m_current->factor.is_analyzed()) return;
  // One symbolic analysis for both factors.
  m_current->factor.analyze(A);
  m_work->factor = m_current->factor.copy_analysis();
}

void AsyncFactor::refactorize_here(const SparseMatrix& A) {
  Slot& c = *m_current;
  try {
    c.factor.factorize(A);
  } catch (const NumericalError& e) {
    c.step = -1;
    throw NumericalError("step " + std::to_string(m_step + 1) + ": " + e.what());
  }
  c.factor.factor_view(c.view);
  c.step = m_step;
}

bool AsyncFactor::conjugate_gradients(const SparseMatrix& A, const VectorX& b, VectorX& x, FactorUpdateReport& report) {
  // Preconditioned CG (Saad 2003, Algorithm 9.1) on the current A with M = the factor's A_k.
  const CholmodFactorization& M = m_current->factor;
  m_z.resize(b.size());  // no-op after the first step
  M.solve(b, x);  // x₀ = A_k⁻¹ b
  const double b_norm = b.norm();
  report.cg_iterations = 0;
  report.cg_residual = 0;
  if (b_norm == 0) return true;
  const double target = m_options.cg_tolerance * b_norm;
  m_r = b;
  m_r.noalias() -= A * x;
  double r_norm = m_r.norm();
  if (r_norm > target) {
    M.solve(m_r, m_z);
    m_p = m_z;
    double rz = m_r.dot(m_z);
    while (report.cg_iterations < m_options.cg_max_iterations) {
      m_q.noalias() = A * m_p;
      const double pq = m_p.dot(m_q);
      if (!(pq > 0)) break;  // breakdown (A not SPD, or NaN): the caller refactorizes
      const double alpha = rz / pq;
      x += alpha * m_p;
      m_r -= alpha * m_q;
      ++report.cg_iterations;
      r_norm = m_r.norm();
      if (r_norm <= target) break;
      M.solve(m_r, m_z);
      const double rz_next = m_r.dot(m_z);
      m_p = m_z + (rz_next / rz) * m_p;
      rz = rz_next;
    }
  }
  report.cg_residual = r_norm / b_norm;
  return r_norm <= target;
}

template <class Prepare>
void AsyncFactor::advance(FactorUpdateReport& report, Prepare&& prepare) {
  m_fork.check("this object's background factorization (factor_update async)");
  ++m_step;
  report = FactorUpdateReport{};
  const long s = m_step;
  const int lag = m_options.lag;
  auto waited = [&report](auto&& wait) {
    const auto t0 = Clock::now();
    wait();
    report.wait_ms += ms_since(t0);
  };
  // (a) Take back the worker's factor: when it is due (deterministic schedule) or finished (latest).
  if (m_in_flight) {
    bool take = lag >= 0 && s - m_work->step >= lag;
    if (!take) {
      std::lock_guard lock(m_mutex);
      take = lag < 0 && m_done;
    }
    if (take) waited([&] { report.work_ms = wait_and_take(); });
  }
  // (b) Hand it this step's input when the schedule says so (latest: whenever it is idle).
  if (!m_in_flight && (lag < 0 || m_last_submit < 0 || s - m_last_submit >= std::max(lag, 1))) {
    prepare();  // the worker is idle: its input is the step's to write
    submit(s);
  }
  // (c) Lag 0, or no factor at all yet (the first step): wait for this one.
  const bool first = m_current->step < 0;
  if (m_in_flight && (first || (lag >= 0 && s - m_work->step >= lag))) waited([&] { report.work_ms = wait_and_take(); });
  report.degraded = first;
}

void AsyncFactor::free_motion(const SparseMatrix& A, const VectorX& b, VectorX& x, FactorUpdateReport& report) {
  analyze_once(A);
  advance(report, [&] {
    SparseMatrix& input = m_work->matrix.A;
    if (input.nonZeros() != A.nonZeros() || input.rows() != A.rows()) input = A;  // first use
    else std::copy(A.valuePtr(), A.valuePtr() + A.nonZeros(), input.valuePtr());
    m_assemble_from = nullptr;
  });
  const long s = m_step;
  if (m_current->step == s || m_options.solve == StaleSolve::direct) {
    // The factor of this very A (the direct solve, as `sync`), or a stale one used as it is.
    m_current->factor.solve(b, x);
  } else if (!conjugate_gradients(A, b, x, report)) {
    // CG did not converge within its cap: a fresh factor, here, then the direct solve.
    const auto t0 = Clock::now();
    refactorize_here(A);
    report.wait_ms += ms_since(t0);
    m_current->factor.solve(b, x);
    report.degraded = true;
  }
  report.factor_age = static_cast<int>(s - m_current->step);
}

namespace {
/// Whether `a` and `b` hold the same positions and orientations, bit for bit (what A is of).
bool same_configuration(const ObjectState& a, const ObjectState& b) {
  auto same = [](const auto& x, const auto& y) {
    return x.size() == y.size() &&
           std::memcmp(x.data(), y.data(), sizeof(*x.data()) * static_cast<std::size_t>(x.size())) == 0;
  };
  return same(a.positions, b.positions) && same(a.orientations, b.orientations);
}
}  // namespace

void AsyncFactor::end_step(const ImplicitEulerSystem& system, const ObjectState& state) {
  if (m_options.mode != FactorUpdateMode::ahead || m_in_flight || !m_current->factor.is_analyzed()) return;
  m_snapshot = state;  // same sizes after the first step: no allocation
  m_assemble_from = &system;
  submit(m_step + 1);
}

const MatrixAssembly& AsyncFactor::begin_ahead_step(const ImplicitEulerSystem& system, const ObjectState& state,
                                                    FactorUpdateReport& report) {
  m_fork.check("this object's background factorization (factor_update ahead)");
  ++m_step;
  report = FactorUpdateReport{};
  const auto t0 = Clock::now();
  if (m_in_flight) report.work_ms = wait_and_take();  // the factor of the state the last step ended at
  if (m_current->step != m_step || !same_configuration(m_snapshot, state)) {
    // The first step, or the state changed between steps: A of this state, here (as `sync`).
    system.assemble_matrix(state, m_current->matrix);
    analyze_once(m_current->matrix.A);
    refactorize_here(m_current->matrix.A);
    report.degraded = true;
  }
  report.wait_ms = ms_since(t0);
  return m_current->matrix;
}

const MatrixAssembly& AsyncFactor::begin_step(const ImplicitEulerSystem& system, const ObjectState& state,
                                              FactorUpdateReport& report) {
  if (m_options.mode == FactorUpdateMode::ahead) return begin_ahead_step(system, state, report);
  ISONEEDLE_ASSERT(m_options.solve == StaleSolve::direct, "a matrix-free step solves with the stale factor directly");
  if (!m_current->factor.is_analyzed()) {
    // First step: A assembled here once for the symbolic analysis of both factors.
    system.assemble_matrix(state, m_current->matrix);
    analyze_once(m_current->matrix.A);
  }
  advance(report, [&] {
    m_snapshot = state;  // same sizes after the first step: no allocation
    m_assemble_from = &system;
  });
  report.factor_age = static_cast<int>(m_step - m_current->step);
  return m_current->matrix;
}

}  // namespace isoneedle::host
