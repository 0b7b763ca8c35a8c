// CholmodFactorization against dense Eigen references on random seeded SPD problems.
#include "isoneedle/host/cholmod_factorization.hpp"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <iostream>
#include <random>
#include <set>
#include <string>
#include <vector>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"
#include "support/seeded.hpp"

namespace isoneedle::host {
namespace {

/// Random sparse SPD matrix (full symmetric storage): a banded "mesh-like" graph with a few
/// long-range couplings; strictly diagonally dominant with positive diagonal, hence SPD.
SparseMatrix random_spd(int n, std::mt19937& rng, int neighbours = 4, int bandwidth = 12) {
  std::uniform_real_distribution<double> val(-1.0, 1.0);
  std::uniform_real_distribution<double> margin(0.1, 1.0);
  std::uniform_int_distribution<int> far(0, std::max(0, n - 1));
  Triplets t;
  std::vector<double> row_sum(static_cast<size_t>(n), 0.0);
  auto couple = [&](int i, int j) {
    if (i == j) return;
    const double v = val(rng);
    t.emplace_back(i, j, v);
    t.emplace_back(j, i, v);
    row_sum[i] += std::abs(v);
    row_sum[j] += std::abs(v);
  };
  for (int i = 1; i < n; ++i) {
    std::uniform_int_distribution<int> near(std::max(0, i - bandwidth), i - 1);
    for (int q = 0; q < neighbours; ++q) couple(i, near(rng));
    if (i % 17 == 0) couple(i, far(rng));
  }
  for (int i = 0; i < n; ++i) t.emplace_back(i, i, row_sum[i] + margin(rng));
  SparseMatrix A(n, n);
  A.setFromTriplets(t.begin(), t.end());
  return A;
}

/// Same pattern, new values: scale off-diagonals randomly, keep dominance.
SparseMatrix revalue(const SparseMatrix& A, std::mt19937& rng) {
  std::uniform_real_distribution<double> s(0.2, 1.5);
  SparseMatrix B = A;
  // symmetric rescale: B = S A S with S diagonal positive keeps SPD and the pattern
  VectorX d(A.rows());
  for (Index i = 0; i < d.size(); ++i) d[i] = s(rng);
  for (int j = 0; j < B.outerSize(); ++j)
    for (SparseMatrix::InnerIterator it(B, j); it; ++it) it.valueRef() *= d[it.row()] * d[it.col()];
  return B;
}

double rel_err(const MatrixX& a, const MatrixX& b) { return (a - b).norm() / std::max(b.norm(), 1e-300); }

const FactorKind kKinds[] = {FactorKind::simplicial_ldlt, FactorKind::supernodal_llt, FactorKind::automatic};
const FillOrdering kOrderings[] = {FillOrdering::automatic, FillOrdering::amd, FillOrdering::metis,
                                   FillOrdering::natural};

TEST(CholmodFactorization, SolvesMatchDenseLdltForAllKindsAndOrderings) {
  SEEDED_RNG(rng);
  std::normal_distribution<double> g;
  for (int n : {1, 2, 7, 40, 150, 400}) {
    const SparseMatrix A = random_spd(n, rng);
    const MatrixX Ad = MatrixX(A);
    const Eigen::LDLT<MatrixX> ref(Ad);
    ASSERT_EQ(ref.info(), Eigen::Success);
    MatrixX B(n, 3);
    for (Index i = 0; i < B.size(); ++i) B.data()[i] = g(rng);
    const MatrixX Xref = ref.solve(B);
    for (FactorKind kind : kKinds) {
      for (FillOrdering ordering : kOrderings) {
        SCOPED_TRACE("n=" + std::to_string(n) + " kind=" + to_string(kind) + " ordering=" + to_string(ordering));
        CholmodFactorization chol({.kind = kind, .ordering = ordering});
        chol.analyze(A);
        chol.factorize(A);
        ASSERT_TRUE(chol.is_factorized());
        EXPECT_EQ(chol.rows(), n);
        if (kind == FactorKind::simplicial_ldlt) {
          EXPECT_FALSE(chol.is_supernodal());
          EXPECT_FALSE(chol.is_llt());
        }
        if (kind == FactorKind::supernodal_llt) {
          EXPECT_TRUE(chol.is_supernodal());
          EXPECT_TRUE(chol.is_llt());
        }
        if (ordering == FillOrdering::natural) {
          EXPECT_EQ(chol.ordering_used(), FillOrdering::natural);
        }
        if (ordering == FillOrdering::amd) {
          EXPECT_EQ(chol.ordering_used(), FillOrdering::amd);
        }
        if (ordering == FillOrdering::metis && n > 1) {
          EXPECT_EQ(chol.ordering_used(), FillOrdering::metis);
        }
        EXPECT_GE(chol.factor_nonzeros(), n);

        VectorX x(n);
        chol.solve(B.col(0), x);
        EXPECT_LE((A * x - B.col(0)).norm() / B.col(0).norm(), 1e-10);
        EXPECT_LE(rel_err(x, Xref.col(0)), 1e-10);
        const MatrixX X = chol.solve(B);
        EXPECT_LE(rel_err(X, Xref), 1e-10);
        EXPECT_LE((Ad * X - B).norm() / B.norm(), 1e-10);
      }
    }
  }
}

TEST(CholmodFactorization, ReadsOnlyTheNamedTriangle) {
  SEEDED_RNG(rng);
  const SparseMatrix A = random_spd(120, rng);
  VectorX b = VectorX::LinSpaced(120, -1.0, 2.0);
  const VectorX xref = MatrixX(A).ldlt().solve(b);
  const SparseMatrix lower = A.triangularView<Eigen::Lower>();
  const SparseMatrix upper = A.triangularView<Eigen::Upper>();
  for (FactorKind kind : {FactorKind::simplicial_ldlt, FactorKind::supernodal_llt}) {
    CholmodFactorization lo({.kind = kind, .triangle = StoredTriangle::lower});
    lo.factorize(lower);
    CholmodFactorization up({.kind = kind, .triangle = StoredTriangle::upper});
    up.factorize(upper);
    CholmodFactorization full_up({.kind = kind, .triangle = StoredTriangle::upper});
    full_up.factorize(A);
    VectorX x1(120), x2(120), x3(120);
    lo.solve(b, x1);
    up.solve(b, x2);
    full_up.solve(b, x3);
    EXPECT_LE(rel_err(x1, xref), 1e-10);
    EXPECT_LE(rel_err(x2, xref), 1e-10);
    EXPECT_LE(rel_err(x3, xref), 1e-10);
  }
}

TEST(CholmodFactorization, RefactorizeReusesAnalysisAndDetectsPatternChange) {
  SEEDED_RNG(rng);
  for (FactorKind kind : {FactorKind::simplicial_ldlt, FactorKind::supernodal_llt}) {
    SCOPED_TRACE(to_string(kind));
    const SparseMatrix A1 = random_spd(200, rng);
    CholmodFactorization chol({.kind = kind, .ordering = FillOrdering::amd});
    chol.analyze(A1);
    chol.factorize(A1);
    EXPECT_EQ(chol.analysis_count(), 1);
    const VectorX b = VectorX::Ones(200);
    for (int step = 0; step < 3; ++step) {
      const SparseMatrix A2 = revalue(A1, rng);
      chol.factorize(A2);
      EXPECT_EQ(chol.analysis_count(), 1) << "same pattern must not re-analyse";
      VectorX x(200);
      chol.solve(b, x);
      EXPECT_LE(rel_err(x, MatrixX(A2).ldlt().solve(b)), 1e-10);
      EXPECT_LE((A2 * x - b).norm() / b.norm(), 1e-10);
    }
    const SparseMatrix A3 = random_spd(200, rng);  // other pattern
    chol.factorize(A3);
    EXPECT_EQ(chol.analysis_count(), 2);
    VectorX x(200);
    chol.solve(b, x);
    EXPECT_LE((A3 * x - b).norm() / b.norm(), 1e-10);
    const SparseMatrix A4 = random_spd(150, rng);  // other size
    chol.factorize(A4);
    EXPECT_EQ(chol.analysis_count(), 3);
    EXPECT_EQ(chol.rows(), 150);
  }
}

TEST(CholmodFactorization, NegativeDiagonalReportsItsColumn) {
  SEEDED_RNG(rng);
  const int n = 80;
  for (FactorKind kind : kKinds) {
    for (FillOrdering ordering : {FillOrdering::natural, FillOrdering::amd, FillOrdering::metis}) {
      for (int c : {0, 13, 57, n - 1}) {
        SCOPED_TRACE(std::string(to_string(kind)) + " " + to_string(ordering) + " column " + std::to_string(c));
        SparseMatrix A = random_spd(n, rng);
        A.coeffRef(c, c) = -1.0;  // rows/columns other than c stay diagonally dominant
        CholmodFactorization chol({.kind = kind, .ordering = ordering});
        const FactorStatus st = chol.try_factorize(A);
        EXPECT_FALSE(st.ok);
        EXPECT_EQ(st.failed_column_of_A, c);
        if (ordering == FillOrdering::natural) {
          EXPECT_EQ(st.failed_column, c);
        }
        EXPECT_FALSE(chol.is_factorized());
        try {
          chol.factorize(A);
          ADD_FAILURE() << "factorize accepted a matrix with a negative diagonal entry";
        } catch (const NumericalError& e) {
          const std::string msg = e.what();
          EXPECT_NE(msg.find("column " + std::to_string(c) + " of A"), std::string::npos) << msg;
        }
        VectorX x(n);
        EXPECT_THROW(chol.solve(VectorX::Ones(n), x), ContractViolation);
        // The same object recovers on an SPD matrix of the same pattern.
        A.coeffRef(c, c) = 100.0;
        chol.factorize(A);
        chol.solve(VectorX::Ones(n), x);
        EXPECT_LE((A * x - VectorX::Ones(n)).norm(), 1e-10 * std::sqrt(double(n)));
      }
    }
  }
}

TEST(CholmodFactorization, IndefiniteTwoByTwoBlockFailsAtItsSecondColumn) {
  // Diagonal matrix except an indefinite block [[1, 2], [2, 1]] (eigenvalues 3 and −1) at
  // columns (c, c+1): with P = I the first column is fine, the pivot of the second is 1 − 4 = −3.
  const int n = 30, c = 11;
  Triplets t;
  for (int i = 0; i < n; ++i) t.emplace_back(i, i, 1.0);
  t.emplace_back(c, c + 1, 2.0);
  t.emplace_back(c + 1, c, 2.0);
  SparseMatrix A(n, n);
  A.setFromTriplets(t.begin(), t.end());
  for (FactorKind kind : kKinds) {
    SCOPED_TRACE(to_string(kind));
    CholmodFactorization chol({.kind = kind, .ordering = FillOrdering::natural});
    const FactorStatus st = chol.try_factorize(A);
    EXPECT_FALSE(st.ok);
    EXPECT_EQ(st.failed_column, c + 1);
    EXPECT_EQ(st.failed_column_of_A, c + 1);
    EXPECT_THROW(chol.factorize(A), NumericalError);
  }
}

/// Dense Pᵀ L D Lᵀ P from a SparseFactor.
MatrixX reconstruct(const SparseFactor& f) {
  MatrixX L = MatrixX::Zero(f.n, f.n);
  for (int j = 0; j < f.n; ++j)
    for (int p = f.col_ptr[j]; p < f.col_ptr[j + 1]; ++p) L(f.row_index[p], j) = f.values[p];
  MatrixX LDLt = f.is_ldlt() ? MatrixX(L * Eigen::Map<const VectorX>(f.diagonal.data(), f.n).asDiagonal() * L.transpose())
                             : MatrixX(L * L.transpose());
  MatrixX A(f.n, f.n);  // A(perm[a], perm[b]) = (L D Lᵀ)(a, b)
  for (int a = 0; a < f.n; ++a)
    for (int b = 0; b < f.n; ++b) A(f.perm[a], f.perm[b]) = LDLt(a, b);
  return A;
}

/// Elimination tree of the symmetric matrix C (full storage), Liu's algorithm with ancestors
/// (Davis 2006, §4.1), independent of CHOLMOD.
std::vector<int> etree(const SparseMatrix& C) {
  const int n = static_cast<int>(C.rows());
  std::vector<int> parent(n, -1), ancestor(n, -1);
  for (int k = 0; k < n; ++k) {
    for (SparseMatrix::InnerIterator it(C, k); it; ++it) {
      for (int i = static_cast<int>(it.row()); i != -1 && i < k;) {
        const int next = ancestor[i];
        ancestor[i] = k;
        if (next == -1) {
          parent[i] = k;
          break;
        }
        i = next;
      }
    }
  }
  return parent;
}

TEST(CholmodFactorization, FactorViewReconstructsAAndCarriesTheEliminationTree) {
  SEEDED_RNG(rng);
  for (int n : {1, 5, 60, 250}) {
    const SparseMatrix A = random_spd(n, rng);
    const double scale = MatrixX(A).cwiseAbs().maxCoeff();
    for (FactorKind kind : {FactorKind::simplicial_ldlt, FactorKind::supernodal_llt}) {
      for (FillOrdering ordering : {FillOrdering::amd, FillOrdering::metis, FillOrdering::natural}) {
        SCOPED_TRACE("n=" + std::to_string(n) + " " + to_string(kind) + " " + to_string(ordering));
        CholmodFactorization chol({.kind = kind, .ordering = ordering});
        chol.factorize(A);
        const SparseFactor f = chol.factor_view();
        ASSERT_EQ(f.n, n);
        ASSERT_EQ(f.col_ptr.size(), size_t(n) + 1);
        ASSERT_EQ(f.nnz(), chol.factor_nonzeros());
        EXPECT_EQ(f.is_ldlt(), kind == FactorKind::simplicial_ldlt);
        // perm is a permutation
        std::vector<int> sorted = f.perm;
        std::sort(sorted.begin(), sorted.end());
        for (int i = 0; i < n; ++i) ASSERT_EQ(sorted[i], i);
        for (int j = 0; j < n; ++j) {
          ASSERT_EQ(f.row_index[f.col_ptr[j]], j) << "diagonal first in column " << j;
          if (f.is_ldlt()) {
            EXPECT_EQ(f.values[f.col_ptr[j]], 1.0);
            EXPECT_GT(f.diagonal[j], 0.0);
          } else {
            EXPECT_GT(f.values[f.col_ptr[j]], 0.0);
          }
          for (int p = f.col_ptr[j] + 1; p < f.col_ptr[j + 1]; ++p) ASSERT_GT(f.row_index[p], f.row_index[p - 1]);
        }
        EXPECT_LE((reconstruct(f) - MatrixX(A)).cwiseAbs().maxCoeff(), 1e-12 * scale);

        // Elimination tree: parent[j] > j, parent[j] = first off-diagonal row of column j, and
        // every L(i, j) ≠ 0 has i on the path from j to the root (the reach property the
        // pruned triangular solves rely on).
        ASSERT_EQ(f.parent.size(), size_t(n));
        for (int j = 0; j < n; ++j) {
          const int first = f.col_ptr[j + 1] - f.col_ptr[j] > 1 ? f.row_index[f.col_ptr[j] + 1] : -1;
          EXPECT_EQ(f.parent[j], first);
          if (f.parent[j] != -1) {
            EXPECT_GT(f.parent[j], j);
          }
          for (int p = f.col_ptr[j] + 1; p < f.col_ptr[j + 1]; ++p) {
            int a = j;
            while (a != -1 && a < f.row_index[p]) a = f.parent[a];
            ASSERT_EQ(a, f.row_index[p]) << "L(" << f.row_index[p] << "," << j << ") is not an ancestor of " << j;
          }
        }
        if (kind == FactorKind::simplicial_ldlt) {
          // The simplicial pattern is exact: its tree is the elimination tree of P A Pᵀ.
          Eigen::PermutationMatrix<Eigen::Dynamic, Eigen::Dynamic, int> P(n);
          for (int k = 0; k < n; ++k) P.indices()[f.perm[k]] = k;  // (P v)[k] = v[perm[k]]
          SparseMatrix C(n, n);
          C = A.twistedBy(P);  // P A Pᵀ
          EXPECT_EQ(f.parent, etree(C));
        }
      }
    }
  }
}

TEST(CholmodFactorization, SparseSolvesGiveTheComplianceFactorization) {
  // X = L⁻¹ P Hᵀ by two sparse solves (CHOLMOD_P, then CHOLMOD_L), then Xᵀ D⁻¹ X = H A⁻¹ Hᵀ.
  SEEDED_RNG(rng);
  const int n = 180, m = 9;
  const SparseMatrix A = random_spd(n, rng);
  std::uniform_int_distribution<int> col(0, n - 1);
  std::uniform_real_distribution<double> w(-1.0, 1.0);
  Triplets t;
  for (int r = 0; r < m; ++r)
    for (int q = 0; q < 4; ++q) t.emplace_back(r, col(rng), w(rng));
  SparseMatrix H(m, n);
  H.setFromTriplets(t.begin(), t.end());
  const SparseMatrix Ht = H.transpose();
  const MatrixX Wref = MatrixX(H) * MatrixX(A).ldlt().solve(MatrixX(Ht));
  for (FactorKind kind : {FactorKind::simplicial_ldlt, FactorKind::supernodal_llt}) {
    SCOPED_TRACE(to_string(kind));
    CholmodFactorization chol({.kind = kind, .ordering = FillOrdering::amd});
    chol.factorize(A);
    const SparseMatrix PHt = chol.solve(Ht, FactorSystem::P);
    const SparseMatrix X = chol.solve(PHt, FactorSystem::L);
    const SparseMatrix DinvX = chol.solve(X, FactorSystem::D);
    const MatrixX W = MatrixX(X.transpose() * DinvX);
    EXPECT_LE(rel_err(W, Wref), 1e-10);
    EXPECT_LT(X.nonZeros(), Index(n) * m) << "X should be sparse (reach-pruned)";
    const SparseMatrix Xa = chol.solve(Ht, FactorSystem::A);
    EXPECT_LE(rel_err(MatrixX(H * Xa), Wref), 1e-10);
    EXPECT_LE(rel_err(chol.solve(MatrixX(Ht), FactorSystem::A), MatrixX(A).ldlt().solve(MatrixX(Ht))), 1e-10);
  }
}

TEST(CholmodFactorization, MovedObjectKeepsItsFactor) {
  SEEDED_RNG(rng);
  const SparseMatrix A = random_spd(50, rng);
  CholmodFactorization a({.kind = FactorKind::supernodal_llt});
  a.factorize(A);
  CholmodFactorization b(std::move(a));
  EXPECT_TRUE(b.is_factorized());
  EXPECT_FALSE(a.is_analyzed());  // NOLINT(bugprone-use-after-move): documented moved-from state
  VectorX x(50);
  b.solve(VectorX::Ones(50), x);
  EXPECT_LE((A * x - VectorX::Ones(50)).norm(), 1e-10 * std::sqrt(50.0));
  CholmodFactorization c;
  c = std::move(b);
  EXPECT_TRUE(c.is_factorized());
  EXPECT_THROW(b.solve(VectorX::Ones(50), x), ContractViolation);  // NOLINT(bugprone-use-after-move)
}

// CHOLMOD's OpenMP parallel regions run inline by default (CholmodOptions::openmp = false): the
// inline supernodal factor must equal the one computed by libgomp's teams, and the regions must
// really have been intercepted (if the symbol binding went straight to libgomp, the count is 0).
TEST(CholmodFactorization, InlineOpenMPRegionsGiveTheTeamsFactor) {
  SEEDED_RNG(rng);
  const SparseMatrix A = random_spd(3000, rng, 8, 60);
  const VectorX b = VectorX::LinSpaced(A.rows(), -1.0, 2.0);
  CholmodFactorization inline_regions({.kind = FactorKind::supernodal_llt});
  CholmodFactorization teams({.kind = FactorKind::supernodal_llt, .openmp = true});
  CholmodFactorization simplicial({.kind = FactorKind::simplicial_ldlt});
  for (int round = 0; round < 2; ++round) {  // the second factorization reuses the analysis
    inline_regions.factorize(A);
    teams.factorize(A);
    simplicial.factorize(A);
    EXPECT_GT(inline_regions.inlined_parallel_regions(), 0) << "GOMP_parallel was not intercepted";
    EXPECT_EQ(teams.inlined_parallel_regions(), 0);
    EXPECT_EQ(simplicial.inlined_parallel_regions(), 0);
    VectorX x_inline(A.rows()), x_teams(A.rows());
    inline_regions.solve(b, x_inline);
    teams.solve(b, x_teams);
    EXPECT_LE((x_inline - x_teams).cwiseAbs().maxCoeff(), 1e-14 * x_teams.cwiseAbs().maxCoeff());
    EXPECT_LE((A * x_inline - b).norm(), 1e-10 * b.norm());
  }
}

TEST(CholmodFactorization, CallOrderIsChecked) {
  CholmodFactorization chol;
  VectorX x(3);
  EXPECT_THROW(chol.solve(VectorX::Ones(3), x), ContractViolation);
  EXPECT_THROW(chol.factor_view(), ContractViolation);
  SparseMatrix rect(3, 4);
  EXPECT_THROW(chol.analyze(rect), ContractViolation);
}

TEST(CholmodFactorization, ReportsAKnownBlas) {
  const std::string v = blas_vendor();
  std::cout << "BLAS in use: " << v << "\n";
  const std::set<std::string> known = {"OpenBLAS", "Intel MKL", "BLIS", "ATLAS", "reference BLAS"};
  EXPECT_TRUE(known.count(v)) << v;
  EXPECT_EQ(blas_is_optimized(), v != "reference BLAS");
}

}  // namespace
}  // namespace isoneedle::host
