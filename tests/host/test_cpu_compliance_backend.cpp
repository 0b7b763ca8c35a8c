// CpuComplianceBackend (reach-pruned W = H A⁻¹ Hᵀ, W_O = H_O A⁻¹ Hᵀ) against dense Eigen.
#include "isoneedle/core/cpu_compliance_backend.hpp"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <random>
#include <set>
#include <string>
#include <vector>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/host/cholmod_factorization.hpp"
#include "support/seeded.hpp"

namespace isoneedle::host {
namespace {

/// Random sparse SPD matrix with 3-DOF node blocks on a banded random node graph (FE-like);
/// diagonally dominant, hence SPD. n = 3 · nodes.
SparseMatrix random_fe_spd(int nodes, std::mt19937& rng) {
  std::uniform_real_distribution<double> val(-1.0, 1.0);
  std::uniform_real_distribution<double> margin(0.1, 1.0);
  const int n = 3 * nodes;
  Triplets t;
  std::vector<double> row_sum(static_cast<size_t>(n), 0.0);
  auto couple_nodes = [&](int a, int b) {
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) {
        const double v = val(rng);
        t.emplace_back(3 * a + i, 3 * b + j, v);
        t.emplace_back(3 * b + j, 3 * a + i, v);
        row_sum[3 * a + i] += std::abs(v);
        row_sum[3 * b + j] += std::abs(v);
      }
  };
  for (int a = 1; a < nodes; ++a) {
    std::uniform_int_distribution<int> near(std::max(0, a - 8), a - 1);
    for (int q = 0; q < 3; ++q) couple_nodes(a, near(rng));
  }
  for (int i = 0; i < n; ++i) t.emplace_back(i, i, row_sum[i] + margin(rng));
  SparseMatrix A(n, n);
  A.setFromTriplets(t.begin(), t.end());
  return A;
}

/// `m by n` constraint rows with 3–12 nonzeros on a few neighbouring DOFs each, like barycentric
/// (4 nodes × 3 DOFs) or beam interpolation rows.
SparseMatrix random_rows(int m, int n, std::mt19937& rng) {
  std::uniform_int_distribution<int> count(3, 12);
  std::uniform_int_distribution<int> anchor(0, n - 1);
  std::uniform_real_distribution<double> w(-1.0, 1.0);
  Triplets t;
  for (int r = 0; r < m; ++r) {
    const int c0 = anchor(rng);
    std::uniform_int_distribution<int> local(std::max(0, c0 - 30), std::min(n - 1, c0 + 30));
    std::set<int> cols;
    const int want = std::min(count(rng), n);
    while (static_cast<int>(cols.size()) < want) cols.insert(local(rng) % n);
    for (int c : cols) t.emplace_back(r, c, w(rng));
  }
  SparseMatrix H(m, n);
  H.setFromTriplets(t.begin(), t.end());
  return H;
}

double rel_max(const MatrixX& a, const MatrixX& b) {
  if (a.size() == 0 && b.size() == 0) return 0.0;
  return (a - b).cwiseAbs().maxCoeff() / std::max(b.cwiseAbs().maxCoeff(), 1e-300);
}

/// Independent dense reference: H_l A⁻¹ H_rᵀ with Eigen's LLᵀ on dense A.
MatrixX dense_ref(const SparseMatrix& A, const SparseMatrix& Hl, const SparseMatrix& Hr) {
  return MatrixX(Hl) * MatrixX(A).llt().solve(MatrixX(Hr).transpose());
}

TEST(CpuComplianceBackend, MatchesDenseComplianceForLdltAndLlt) {
  SEEDED_RNG(rng);
  for (int nodes : {4, 40, 150}) {
    const SparseMatrix A = random_fe_spd(nodes, rng);
    const int n = 3 * nodes;
    const MatrixX Ainv = MatrixX(A).llt().solve(MatrixX::Identity(n, n));
    for (FactorKind kind : {FactorKind::simplicial_ldlt, FactorKind::supernodal_llt}) {
      for (FillOrdering ordering : {FillOrdering::amd, FillOrdering::metis, FillOrdering::natural}) {
        CholmodFactorization chol({.kind = kind, .ordering = ordering});
        chol.factorize(A);
        CpuComplianceBackend backend(chol.factor_view());
        ASSERT_TRUE(backend.has_factor());
        for (int m : {1, 2, 13, 50}) {
          for (int k : {0, 1, 8}) {
            SCOPED_TRACE("n=" + std::to_string(n) + " " + to_string(kind) + " " + to_string(ordering) +
                         " m=" + std::to_string(m) + " k=" + std::to_string(k));
            const SparseMatrix H = random_rows(m, n, rng);
            const SparseMatrix H_O = random_rows(k, n, rng);
            MatrixX W, W_O;
            backend.compute(H, H_O, W, W_O);
            ASSERT_EQ(W.rows(), m);
            ASSERT_EQ(W.cols(), m);
            ASSERT_EQ(W_O.rows(), k);
            ASSERT_EQ(W_O.cols(), m);
            const MatrixX Ainv_Ht = Ainv * MatrixX(H).transpose();
            EXPECT_LE(rel_max(W, MatrixX(H) * Ainv_Ht), 1e-10);
            if (k > 0) {
              EXPECT_LE(rel_max(W_O, MatrixX(H_O) * Ainv_Ht), 1e-10);
            }
            EXPECT_TRUE(W == W.transpose()) << "W must be exactly symmetric";
            const ComplianceWork& work = backend.last_work();
            EXPECT_GT(work.x_nonzeros, 0);
            EXPECT_LE(work.solve_flops, work.dense_solve_flops);
          }
        }
      }
    }
  }
}

TEST(CpuComplianceBackend, ReachPruningSkipsWorkOnLargerProblems) {
  // A barycentric-like row touches a few DOFs: its reach is a few tree paths, far from all n rows.
  SEEDED_RNG(rng);
  const SparseMatrix A = random_fe_spd(300, rng);
  CholmodFactorization chol({.kind = FactorKind::simplicial_ldlt, .ordering = FillOrdering::metis});
  chol.factorize(A);
  CpuComplianceBackend backend(chol.factor_view());
  const SparseMatrix H = random_rows(20, 900, rng);
  MatrixX W, W_O;
  backend.compute(H, SparseMatrix(0, 900), W, W_O);
  EXPECT_LE(rel_max(W, dense_ref(A, H, H)), 1e-10);
  EXPECT_LT(backend.last_work().solve_flops, 0.9 * backend.last_work().dense_solve_flops);
  EXPECT_LT(backend.last_work().x_nonzeros, Index(20) * 900);
}

TEST(CpuComplianceBackend, ReachIsTopologicalAndCoversTheSolution) {
  SEEDED_RNG(rng);
  const SparseMatrix A = random_fe_spd(60, rng);
  const int n = 180;
  CholmodFactorization chol({.kind = FactorKind::supernodal_llt, .ordering = FillOrdering::amd});
  chol.factorize(A);
  const SparseFactor f = chol.factor_view();
  CpuComplianceBackend backend;
  backend.set_factor(f);
  MatrixX L = MatrixX::Zero(n, n);
  for (int j = 0; j < n; ++j)
    for (int p = f.col_ptr[j]; p < f.col_ptr[j + 1]; ++p) L(f.row_index[p], j) = f.values[p];
  std::uniform_int_distribution<int> row(0, n - 1);
  for (int trial = 0; trial < 20; ++trial) {
    std::vector<int> start = {row(rng), row(rng), row(rng)};
    const std::vector<int> r = backend.reach(start);
    std::vector<int> pos(n, -1);
    for (size_t t = 0; t < r.size(); ++t) pos[r[t]] = static_cast<int>(t);
    for (int s : start) EXPECT_GE(pos[s], 0);
    for (int j : r) {
      if (f.parent[j] != -1) {
        ASSERT_GE(pos[f.parent[j]], 0) << "reach must be closed under parent";
        EXPECT_GT(pos[f.parent[j]], pos[j]) << "children before parents";
      }
    }
    VectorX b = VectorX::Zero(n);
    for (int s : start) b[s] = 1.0 + s;
    const VectorX x = L.triangularView<Eigen::Lower>().solve(b);
    for (int i = 0; i < n; ++i)
      if (pos[i] < 0) {
        EXPECT_EQ(x[i], 0.0) << "nonzero of L^-1 b outside the reach at row " << i;
      }
  }
}

TEST(CpuComplianceBackend, SamePatternFactorReusesStorageAndNewPatternWorks) {
  SEEDED_RNG(rng);
  const SparseMatrix A = random_fe_spd(50, rng);
  const int n = 150;
  CholmodFactorization chol({.kind = FactorKind::simplicial_ldlt, .ordering = FillOrdering::amd});
  chol.factorize(A);
  CpuComplianceBackend backend(chol.factor_view());
  const double* storage = backend.factor().values.data();
  const SparseMatrix H = random_rows(10, n, rng);
  const SparseMatrix H_O = random_rows(4, n, rng);
  MatrixX W, W_O;
  for (int step = 0; step < 3; ++step) {
    SparseMatrix A2 = A;  // same pattern, new values: A2 = S A S, S positive diagonal
    std::uniform_real_distribution<double> s(0.3, 2.0);
    VectorX d(n);
    for (int i = 0; i < n; ++i) d[i] = s(rng);
    for (int j = 0; j < n; ++j)
      for (SparseMatrix::InnerIterator it(A2, j); it; ++it) it.valueRef() *= d[it.row()] * d[it.col()];
    chol.factorize(A2);
    backend.set_factor(chol.factor_view());
    EXPECT_EQ(backend.factor().values.data(), storage) << "same pattern must not reallocate";
    backend.compute(H, H_O, W, W_O);
    EXPECT_LE(rel_max(W, dense_ref(A2, H, H)), 1e-10);
    EXPECT_LE(rel_max(W_O, dense_ref(A2, H_O, H)), 1e-10);
  }
  const SparseMatrix B = random_fe_spd(70, rng);  // other pattern and size
  chol.factorize(B);
  backend.set_factor(chol.factor_view());
  const SparseMatrix HB = random_rows(7, 210, rng);
  backend.compute(HB, SparseMatrix(0, 0), W, W_O);
  EXPECT_LE(rel_max(W, dense_ref(B, HB, HB)), 1e-10);
  EXPECT_EQ(W_O.rows(), 0);
  EXPECT_EQ(W_O.cols(), 7);
}

TEST(CpuComplianceBackend, EmptyConstraintSetsWork) {
  SEEDED_RNG(rng);
  const SparseMatrix A = random_fe_spd(10, rng);
  CholmodFactorization chol;
  chol.factorize(A);
  CpuComplianceBackend backend(chol.factor_view());
  MatrixX W(3, 3), W_O(3, 3);
  backend.compute(SparseMatrix(0, 30), random_rows(5, 30, rng), W, W_O);  // m = 0
  EXPECT_EQ(W.rows(), 0);
  EXPECT_EQ(W.cols(), 0);
  EXPECT_EQ(W_O.rows(), 5);
  EXPECT_EQ(W_O.cols(), 0);
  const SparseMatrix H = random_rows(6, 30, rng);
  backend.compute(H, SparseMatrix(0, 30), W, W_O);  // k = 0
  EXPECT_EQ(W_O.rows(), 0);
  EXPECT_LE(rel_max(W, dense_ref(A, H, H)), 1e-10);
  EXPECT_LE(rel_max(backend.compliance(H), W), 0.0);
}

TEST(CpuComplianceBackend, ContractsAreChecked) {
  CpuComplianceBackend backend;
  MatrixX W, W_O;
  EXPECT_THROW(backend.compute(SparseMatrix(2, 5), SparseMatrix(0, 5), W, W_O), ContractViolation);

  // A pattern that violates the elimination-tree property: L(2,0) ≠ 0 but column 1 (the parent
  // of 0) has no row 2, so a pruned solve would miss fill.
  SparseFactor bad;
  bad.n = 3;
  bad.perm = {0, 1, 2};
  bad.col_ptr = {0, 3, 4, 5};
  bad.row_index = {0, 1, 2, 1, 2};
  bad.values = {1.0, 0.5, 0.5, 1.0, 1.0};
  bad.diagonal = {1.0, 1.0, 1.0};
  bad.parent = {1, -1, -1};
  EXPECT_THROW(backend.set_factor(bad), InputError);
  EXPECT_FALSE(backend.has_factor());
  SparseFactor good = bad;  // add L(2,1): now parent(1) = 2 and the property holds
  good.col_ptr = {0, 3, 5, 6};
  good.row_index = {0, 1, 2, 1, 2, 2};
  good.values = {1.0, 0.5, 0.5, 1.0, 0.25, 1.0};
  good.parent = {1, 2, -1};
  backend.set_factor(good);
  EXPECT_THROW(backend.compute(SparseMatrix(2, 4), SparseMatrix(0, 3), W, W_O), ContractViolation);
  SparseFactor wrong_parent = good;
  wrong_parent.parent = {2, 2, -1};
  EXPECT_THROW(backend.set_factor(wrong_parent), InputError);
}

TEST(CpuComplianceBackend, HandBuiltFactorGivesTheExactCompliance) {
  // A = Pᵀ L D Lᵀ P from the 3×3 factor above with P swapping DOFs 0 and 2; compare to dense.
  SparseFactor f;
  f.n = 3;
  f.perm = {2, 1, 0};
  f.col_ptr = {0, 3, 5, 6};
  f.row_index = {0, 1, 2, 1, 2, 2};
  f.values = {1.0, 0.5, -0.5, 1.0, 0.25, 1.0};
  f.diagonal = {2.0, 3.0, 0.5};
  f.parent = {1, 2, -1};
  MatrixX L = MatrixX::Zero(3, 3);
  for (int j = 0; j < 3; ++j)
    for (int p = f.col_ptr[j]; p < f.col_ptr[j + 1]; ++p) L(f.row_index[p], j) = f.values[p];
  const MatrixX PAPt = L * Eigen::Vector3d(2.0, 3.0, 0.5).asDiagonal() * L.transpose();
  MatrixX Ad(3, 3);
  for (int a = 0; a < 3; ++a)
    for (int b = 0; b < 3; ++b) Ad(f.perm[a], f.perm[b]) = PAPt(a, b);
  const SparseMatrix A = Ad.sparseView();
  SparseMatrix H(2, 3);
  H.insert(0, 0) = 1.0;
  H.insert(1, 2) = 2.0;
  H.insert(1, 1) = -1.0;
  H.makeCompressed();
  CpuComplianceBackend backend;
  backend.set_factor(f);
  MatrixX W, W_O;
  backend.compute(H, H, W, W_O);
  const MatrixX ref = MatrixX(H) * Ad.inverse() * MatrixX(H).transpose();
  EXPECT_LE(rel_max(W, ref), 1e-13);
  EXPECT_LE(rel_max(W_O, ref), 1e-13);
  EXPECT_LE(rel_max(dense_compliance(A, H, H), ref), 1e-13);
}

TEST(CpuComplianceBackend, DenseComplianceRejectsIndefiniteMatrices) {
  MatrixX Ad(2, 2);
  Ad << 1.0, 2.0, 2.0, 1.0;
  const SparseMatrix A = Ad.sparseView();
  SparseMatrix H(1, 2);
  H.insert(0, 0) = 1.0;
  EXPECT_THROW(dense_compliance(A, H, H), NumericalError);
}

}  // namespace
}  // namespace isoneedle::host
