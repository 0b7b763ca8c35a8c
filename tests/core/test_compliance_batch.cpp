// The batched compliance call (ComplianceBackend::compute_all, compute_compliance): the jobs of
// backends with one batch key reach one compute_all() of that batch, in their order; the rest are
// computed alone; the decorators forward their jobs as one batch; and every W and W_O is, to the
// bit, the one of compute() on the job's own backend.
#include <gtest/gtest.h>

#include <cmath>
#include <memory>
#include <random>
#include <span>
#include <string>
#include <vector>

#include "isoneedle/core/checked_compliance_backend.hpp"
#include "isoneedle/core/compliance_backend.hpp"
#include "isoneedle/core/cpu_compliance_backend.hpp"
#include "isoneedle/core/error.hpp"
#include "support/seeded.hpp"

namespace isoneedle {
namespace {

/// A factor L D Lᵀ of size n with a unit bidiagonal L (its elimination tree a chain), random
/// entries and D > 0, and the reversed permutation.
SparseFactor chain_factor(int n, std::mt19937& rng) {
  std::uniform_real_distribution<double> u(-0.3, 0.3);
  SparseFactor f;
  f.n = n;
  f.perm.resize(n);
  for (int k = 0; k < n; ++k) f.perm[k] = n - 1 - k;  // reversed: P is not the identity
  f.col_ptr.assign(1, 0);
  f.parent.assign(n, -1);
  for (int j = 0; j < n; ++j) {
    f.row_index.push_back(j);
    f.values.push_back(1.0);
    if (j + 1 < n) {
      f.row_index.push_back(j + 1);
      f.values.push_back(u(rng));
      f.parent[j] = j + 1;
    }
    f.col_ptr.push_back(static_cast<int>(f.row_index.size()));
    f.diagonal.push_back(1.0 + std::abs(u(rng)));
  }
  return f;
}

SparseMatrix random_rows(int rows, int n, std::mt19937& rng) {
  std::uniform_int_distribution<int> dof(0, n - 1);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  Triplets t;
  for (int r = 0; r < rows; ++r)
    for (int e = 0; e < 3; ++e) t.emplace_back(r, dof(rng), u(rng));
  SparseMatrix H(rows, n);
  H.setFromTriplets(t.begin(), t.end());
  return H;
}

bool same_bits(const MatrixX& a, const MatrixX& b) {
  return a.rows() == b.rows() && a.cols() == b.cols() && (a.array() == b.array()).all();
}

/// A CPU backend in a batch of its own key, recording the jobs each compute_all() received.
class Batching final : public ComplianceBackend {
public:
  Batching(const void* key, std::vector<std::vector<int>>* calls, int id) : m_key(key), m_calls(calls), m_id(id) {}
  std::string name() const override { return "batching"; }
  void set_factor(const SparseFactor& f) override { m_cpu.set_factor(f); }
  void compute(const SparseMatrix& H, const SparseMatrix& H_O, MatrixX& W, MatrixX& W_O) override {
    m_calls->push_back({-m_id});  // alone
    m_cpu.compute(H, H_O, W, W_O);
  }
  const void* batch_key() const override { return m_key; }
  void compute_all(std::span<ComplianceJob> jobs) override {
    std::vector<int>& call = m_calls->emplace_back();
    for (ComplianceJob& job : jobs) {
      auto& b = static_cast<Batching&>(*job.backend);
      EXPECT_EQ(b.m_key, m_key) << "a job of another batch";
      call.push_back(b.m_id);
      b.m_cpu.compute(*job.H, *job.H_O, *job.W, *job.W_O);
    }
  }

private:
  const void* m_key;
  std::vector<std::vector<int>>* m_calls;
  int m_id;
  CpuComplianceBackend m_cpu;
};

struct Objects {
  std::vector<SparseFactor> factors;
  std::vector<SparseMatrix> H, H_O;
  std::vector<MatrixX> W, W_O;  // per object, by its own compute()
};

Objects make_objects(int count, std::mt19937& rng) {
  Objects o;
  for (int i = 0; i < count; ++i) {
    const int n = 20 + 7 * i;
    o.factors.push_back(chain_factor(n, rng));
    o.H.push_back(random_rows(5 + i, n, rng));
    o.H_O.push_back(random_rows(i % 3, n, rng));
    CpuComplianceBackend cpu(o.factors.back());
    cpu.compute(o.H.back(), o.H_O.back(), o.W.emplace_back(), o.W_O.emplace_back());
  }
  return o;
}

TEST(ComplianceBatch, JobsOfOneKeyReachOneComputeAllInTheirOrderAndTheRestRunAlone) {
  SEEDED_RNG(rng);
  const Objects o = make_objects(6, rng);
  const char key_a = 0, key_b = 0;
  std::vector<std::vector<int>> calls;
  std::vector<std::unique_ptr<ComplianceBackend>> backends;
  backends.push_back(std::make_unique<Batching>(&key_a, &calls, 1));
  backends.push_back(std::make_unique<Batching>(nullptr, &calls, 2));
  backends.push_back(std::make_unique<Batching>(&key_b, &calls, 3));
  backends.push_back(std::make_unique<Batching>(&key_a, &calls, 4));
  backends.push_back(std::make_unique<CpuComplianceBackend>());
  backends.push_back(std::make_unique<Batching>(&key_b, &calls, 6));
  std::vector<MatrixX> W(6), W_O(6);
  std::vector<ComplianceJob> jobs;
  for (int i = 0; i < 6; ++i) {
    backends[i]->set_factor(o.factors[i]);
    jobs.push_back({backends[i].get(), &o.H[i], &o.H_O[i], &W[i], &W_O[i]});
  }
  compute_compliance(jobs);
  const std::vector<std::vector<int>> expected{{1, 4}, {-2}, {3, 6}};
  EXPECT_EQ(calls, expected);
  for (int i = 0; i < 6; ++i) {
    EXPECT_TRUE(same_bits(W[i], o.W[i])) << "object " << i;
    EXPECT_TRUE(same_bits(W_O[i], o.W_O[i])) << "object " << i;
  }
}

TEST(ComplianceBatch, DecoratorsForwardTheirJobsAsOneBatchWithTheSameBits) {
  SEEDED_RNG(rng);
  const Objects o = make_objects(4, rng);
  const char key = 0;
  std::vector<std::vector<int>> calls;
  std::vector<std::unique_ptr<ComplianceBackend>> checked, fallback;
  for (int i = 0; i < 4; ++i) {
    checked.push_back(std::make_unique<CheckedComplianceBackend>(std::make_unique<Batching>(&key, &calls, 10 + i),
                                                                 std::make_unique<CpuComplianceBackend>()));
    fallback.push_back(std::make_unique<FallbackComplianceBackend>(std::make_unique<Batching>(&key, &calls, 20 + i),
                                                                   std::make_unique<CpuComplianceBackend>()));
  }
  std::vector<MatrixX> W(8), W_O(8);
  std::vector<ComplianceJob> jobs;
  for (int i = 0; i < 4; ++i) {
    checked[i]->set_factor(o.factors[i]);
    fallback[i]->set_factor(o.factors[i]);
    jobs.push_back({checked[i].get(), &o.H[i], &o.H_O[i], &W[i], &W_O[i]});
    jobs.push_back({fallback[i].get(), &o.H[i], &o.H_O[i], &W[4 + i], &W_O[4 + i]});
  }
  compute_compliance(jobs);
  const std::vector<std::vector<int>> expected{{10, 11, 12, 13}, {20, 21, 22, 23}};
  EXPECT_EQ(calls, expected) << "the wrapped backends of each decorator kind in one batch";
  for (int i = 0; i < 8; ++i) {
    EXPECT_TRUE(same_bits(W[i], o.W[i % 4])) << "job " << i;
    EXPECT_TRUE(same_bits(W_O[i], o.W_O[i % 4])) << "job " << i;
  }
  for (int i = 0; i < 4; ++i) {
    const auto& c = static_cast<const CheckedComplianceBackend&>(*checked[i]);
    EXPECT_EQ(c.last_W().max_absolute, 0.0) << "the tested backend's W is the reference's";
    EXPECT_EQ(c.last_W_O().max_absolute, 0.0);
  }
}

/// Fails in compute_all() with an isoneedle::Error, as a lost device does.
class FailingBatch final : public ComplianceBackend {
public:
  std::string name() const override { return "failing"; }
  void set_factor(const SparseFactor&) override {}
  void compute(const SparseMatrix&, const SparseMatrix&, MatrixX&, MatrixX&) override { throw NumericalError("failed alone"); }
  const void* batch_key() const override { return &k_key; }
  void compute_all(std::span<ComplianceJob>) override { throw NumericalError("the batch failed"); }

private:
  static constexpr char k_key = 0;
};

TEST(ComplianceBatch, AFailedBatchMovesEachFallbackOfItToItsFallback) {
  SEEDED_RNG(rng);
  const Objects o = make_objects(3, rng);
  std::vector<std::unique_ptr<FallbackComplianceBackend>> backends;
  std::vector<MatrixX> W(3), W_O(3);
  std::vector<ComplianceJob> jobs;
  for (int i = 0; i < 3; ++i) {
    backends.push_back(std::make_unique<FallbackComplianceBackend>(std::make_unique<FailingBatch>(),
                                                                   std::make_unique<CpuComplianceBackend>()));
    backends[i]->set_factor(o.factors[i]);
    jobs.push_back({backends[i].get(), &o.H[i], &o.H_O[i], &W[i], &W_O[i]});
  }
  compute_compliance(jobs);
  for (int i = 0; i < 3; ++i) {
    EXPECT_TRUE(backends[i]->fell_back());
    EXPECT_NE(backends[i]->failure().find("the batch failed"), std::string::npos) << backends[i]->failure();
    EXPECT_TRUE(same_bits(W[i], o.W[i])) << "object " << i;
    EXPECT_TRUE(same_bits(W_O[i], o.W_O[i])) << "object " << i;
  }
  // Afterwards on the fallback, still in one call.
  compute_compliance(jobs);
  for (int i = 0; i < 3; ++i) EXPECT_TRUE(same_bits(W[i], o.W[i])) << "object " << i;
}

/// Computes on the CPU and takes the correction, which fails in `failing` half with an
/// isoneedle::Error, as a device lost during the correction does.
class FailingCorrection final : public ComplianceBackend {
public:
  explicit FailingCorrection(bool in_finish) : m_in_finish(in_finish) {}
  std::string name() const override { return "failing correction"; }
  void set_factor(const SparseFactor& f) override { m_inner.set_factor(f); }
  void compute(const SparseMatrix& H, const SparseMatrix& H_O, MatrixX& W, MatrixX& W_O) override { m_inner.compute(H, H_O, W, W_O); }
  bool begin_correction(const VectorX&) override {
    if (!m_in_finish) throw NumericalError("the begin failed");
    return true;
  }
  bool finish_correction(VectorX&) override { throw NumericalError("the finish failed"); }

private:
  bool m_in_finish;
  CpuComplianceBackend m_inner;
};

// A correction that fails in either half is declined (the caller solves with its own factor) and
// switches the backend to its fallback for good; dx is left alone.
TEST(ComplianceBatch, AFailedCorrectionIsDeclinedAndFallsBack) {
  SEEDED_RNG(rng);
  const Objects o = make_objects(1, rng);
  for (const bool in_finish : {false, true}) {
    FallbackComplianceBackend b(std::make_unique<FailingCorrection>(in_finish), std::make_unique<CpuComplianceBackend>());
    b.set_factor(o.factors[0]);
    MatrixX W, W_O;
    b.compute(o.H[0], o.H_O[0], W, W_O);
    const VectorX lambda = VectorX::Ones(o.H[0].rows());
    VectorX dx = VectorX::Constant(3, 7.0);
    EXPECT_EQ(b.begin_correction(lambda), in_finish);
    if (in_finish) {
      EXPECT_FALSE(b.finish_correction(dx));
    }
    EXPECT_TRUE(b.fell_back());
    EXPECT_NE(b.failure().find(in_finish ? "the finish failed" : "the begin failed"), std::string::npos) << b.failure();
    EXPECT_TRUE((dx.array() == 7.0).all());
    EXPECT_FALSE(b.correction(lambda, dx)) << "the fallback declines: the CPU backend has no device correction";
    b.compute(o.H[0], o.H_O[0], W, W_O);
    EXPECT_TRUE(same_bits(W, o.W[0])) << "the fallback computes";
  }
  // A failure in a batch's begin (begin_corrections) moves every backend of it to its fallback.
  const Objects two = make_objects(2, rng);
  std::vector<std::unique_ptr<FallbackComplianceBackend>> backends;
  std::vector<VectorX> lambdas;
  std::vector<CorrectionJob> jobs;
  for (int i = 0; i < 2; ++i) {
    backends.push_back(std::make_unique<FallbackComplianceBackend>(std::make_unique<FailingCorrection>(false),
                                                                   std::make_unique<CpuComplianceBackend>()));
    backends[i]->set_factor(two.factors[i]);
    lambdas.push_back(VectorX::Ones(two.H[i].rows()));
  }
  for (int i = 0; i < 2; ++i) jobs.push_back({backends[i].get(), &lambdas[i], i, true});
  begin_corrections(jobs);
  for (const CorrectionJob& job : jobs) {
    EXPECT_FALSE(job.begun);
    EXPECT_TRUE(backends[job.object]->fell_back());
    MatrixX W, W_O;
    backends[job.object]->compute(two.H[job.object], two.H_O[job.object], W, W_O);
    EXPECT_TRUE(same_bits(W, two.W[job.object])) << "the fallback has the factor";
  }
}

/// A device-like batch: begin_compute_all() notes "begin" (and, with `fail_in_finish`, that its
/// finish will throw an isoneedle::Error), finish_compute_all() notes "finish" and computes the
/// jobs on the CPU. Alone (compute()), it notes "alone".
class DeviceLike final : public ComplianceBackend {
public:
  DeviceLike(std::vector<std::string>* log, bool fail_in_finish) : m_log(log), m_fail(fail_in_finish) {}
  std::string name() const override { return "device-like"; }
  void set_factor(const SparseFactor& f) override { m_cpu.set_factor(f); }
  void compute(const SparseMatrix& H, const SparseMatrix& H_O, MatrixX& W, MatrixX& W_O) override {
    m_log->push_back("alone");
    m_cpu.compute(H, H_O, W, W_O);
  }
  const void* batch_key() const override { return &k_key; }
  bool begin_compute_all(std::span<ComplianceJob> jobs) override {
    m_log->push_back("begin " + std::to_string(jobs.size()));
    return true;
  }
  void finish_compute_all(std::span<ComplianceJob> jobs) override {
    m_log->push_back("finish");
    if (m_fail) throw NumericalError("the device's batch failed");
    for (ComplianceJob& job : jobs) static_cast<DeviceLike&>(*job.backend).m_cpu.compute(*job.H, *job.H_O, *job.W, *job.W_O);
  }

private:
  static constexpr char k_key = 0;
  std::vector<std::string>* m_log;
  bool m_fail;
  CpuComplianceBackend m_cpu;
};

/// A CPU backend that notes "cpu" for each job it computes.
class NotingCpu final : public ComplianceBackend {
public:
  explicit NotingCpu(std::vector<std::string>* log) : m_log(log) {}
  std::string name() const override { return "noting cpu"; }
  void set_factor(const SparseFactor& f) override { m_cpu.set_factor(f); }
  void compute(const SparseMatrix& H, const SparseMatrix& H_O, MatrixX& W, MatrixX& W_O) override {
    m_log->push_back("cpu");
    m_cpu.compute(H, H_O, W, W_O);
  }

private:
  std::vector<std::string>* m_log;
  CpuComplianceBackend m_cpu;
};

// A batch that computes asynchronously is begun before the CPU's jobs and finished after them, with
// the bits of each job's own compute(); behind the fallback decorator too, where a failure in the
// finish moves the batch to its fallbacks, which compute the same W.
TEST(ComplianceBatch, ADevicesBatchRunsWhileTheCpuComputesTheOtherJobs) {
  SEEDED_RNG(rng);
  const Objects o = make_objects(4, rng);
  for (const int variant : {0, 1, 2}) {  // bare, behind the fallback, behind the fallback and failing
    SCOPED_TRACE("variant " + std::to_string(variant));
    std::vector<std::string> log;
    std::vector<std::unique_ptr<ComplianceBackend>> backends;
    for (int i = 0; i < 4; ++i) {
      if (i == 0 || i == 2) {
        backends.push_back(std::make_unique<NotingCpu>(&log));
        continue;
      }
      auto device = std::make_unique<DeviceLike>(&log, variant == 2);
      if (variant == 0) backends.push_back(std::move(device));
      else backends.push_back(std::make_unique<FallbackComplianceBackend>(std::move(device), std::make_unique<CpuComplianceBackend>()));
    }
    std::vector<MatrixX> W(4), W_O(4);
    std::vector<ComplianceJob> jobs;
    for (int i = 0; i < 4; ++i) {
      backends[i]->set_factor(o.factors[i]);
      jobs.push_back({backends[i].get(), &o.H[i], &o.H_O[i], &W[i], &W_O[i]});
    }
    compute_compliance(jobs);
    EXPECT_EQ(log, (std::vector<std::string>{"begin 2", "cpu", "cpu", "finish"}));
    for (int i = 0; i < 4; ++i) {
      EXPECT_TRUE(same_bits(W[i], o.W[i])) << "object " << i;
      EXPECT_TRUE(same_bits(W_O[i], o.W_O[i])) << "object " << i;
    }
    for (int i : {1, 3}) {
      if (variant > 0) {
        EXPECT_EQ(static_cast<FallbackComplianceBackend&>(*backends[i]).fell_back(), variant == 2);
      }
    }
    if (variant == 2) {
      log.clear();
      compute_compliance(jobs);  // on the fallbacks now: synchronously, the same W
      EXPECT_EQ(log, (std::vector<std::string>{"cpu", "cpu"}));
      for (int i = 0; i < 4; ++i) EXPECT_TRUE(same_bits(W[i], o.W[i])) << "object " << i;
    }
  }
}

}  // namespace
}  // namespace isoneedle
