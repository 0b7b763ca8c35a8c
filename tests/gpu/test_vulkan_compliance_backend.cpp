// VulkanComplianceBackend against references: W = H A⁻¹ Hᵀ and W_O = H_O A⁻¹ Hᵀ (docs/design.md §5)
// on seeded random SPD systems, with LDLᵀ and LLᵀ factors, the validation layer on, and zero
// validation errors required at the end of every test. Also buffer reuse and the failure paths.
#include <gtest/gtest.h>

#include <Eigen/SparseCholesky>
#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <numeric>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/checked_compliance_backend.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/gpu/vulkan_compliance_backend.hpp"
#include "isoneedle/host/cholmod_factorization.hpp"
#include "isoneedle/core/cpu_compliance_backend.hpp"
#include "support/seeded.hpp"

namespace isoneedle::gpu {
namespace {

bool cpu_only() {
  const char* v = std::getenv("ISONEEDLE_CPU_ONLY");
  return v != nullptr && std::strcmp(v, "1") == 0;
}

/// A 3-D grid of nodes with 3 DOFs each, neighbours coupled by random 3×3 blocks, made SPD by
/// diagonal dominance: the sparsity of a tetrahedral FE stiffness plus mass term.
SparseMatrix random_spd(int nx, int ny, int nz, std::mt19937& rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  const int nodes = nx * ny * nz;
  const int n = 3 * nodes;
  auto id = [&](int i, int j, int k) { return (k * ny + j) * nx + i; };
  Triplets t;
  VectorX row_sum = VectorX::Zero(n);
  for (int k = 0; k < nz; ++k)
    for (int j = 0; j < ny; ++j)
      for (int i = 0; i < nx; ++i)
        for (int dk = 0; dk <= 1; ++dk)
          for (int dj = -1; dj <= 1; ++dj)
            for (int di = -1; di <= 1; ++di) {
              const int a = id(i, j, k);
              const int ii = i + di, jj = j + dj, kk = k + dk;
              if (ii < 0 || jj < 0 || ii >= nx || jj >= ny || kk >= nz) continue;
              const int b = id(ii, jj, kk);
              if (b <= a) continue;
              for (int r = 0; r < 3; ++r)
                for (int c = 0; c < 3; ++c) {
                  const double v = u(rng);
                  t.emplace_back(3 * a + r, 3 * b + c, v);
                  t.emplace_back(3 * b + c, 3 * a + r, v);
                  row_sum[3 * a + r] += std::abs(v);
                  row_sum[3 * b + c] += std::abs(v);
                }
            }
  for (int i = 0; i < n; ++i) t.emplace_back(i, i, row_sum[i] + 0.5 + 0.5 * (u(rng) + 1.0));
  SparseMatrix A(n, n);
  A.setFromTriplets(t.begin(), t.end());
  return A;
}

/// `rows by n` constraint rows: each couples 4 random nodes with barycentric-like weights along a
/// random direction (a tissue point), as the needle–tissue rows of docs/design.md §4.4 do.
SparseMatrix random_constraints(int rows, int n, std::mt19937& rng) {
  std::uniform_int_distribution<int> node(0, n / 3 - 1);
  std::uniform_real_distribution<double> u(0.05, 1.0);
  std::normal_distribution<double> g;
  Triplets t;
  for (int r = 0; r < rows; ++r) {
    Vec3 dir(g(rng), g(rng), g(rng));
    dir.normalize();
    for (int v = 0; v < 4; ++v) {
      const int nd = node(rng);
      const double w = u(rng);
      for (int d = 0; d < 3; ++d) t.emplace_back(r, 3 * nd + d, w * dir[d]);
    }
  }
  SparseMatrix H(rows, n);
  H.setFromTriplets(t.begin(), t.end());
  return H;
}

/// `rows by n` objective selector: one DOF per row (H_O = Ī_O, paper §III-C).
SparseMatrix random_selector(int rows, int n, std::mt19937& rng) {
  std::uniform_int_distribution<int> dof(0, n - 1);
  Triplets t;
  for (int r = 0; r < rows; ++r) t.emplace_back(r, dof(rng), 1.0);
  SparseMatrix H(rows, n);
  H.setFromTriplets(t.begin(), t.end());
  return H;
}

/// A dense n × n SPD matrix M Mᵀ / n + I (M uniform in [-1, 1]): one supernode of n columns.
SparseMatrix dense_spd(int n, std::mt19937& rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  const MatrixX M = MatrixX::NullaryExpr(n, n, [&] { return u(rng); });
  return MatrixX(M * M.transpose() / n + MatrixX::Identity(n, n)).sparseView();
}

/// The identity ordering 0..n-1 (the factor keeps the matrix's own order).
std::vector<int> natural_order(int n) {
  std::vector<int> order(n);
  std::iota(order.begin(), order.end(), 0);
  return order;
}

/// A seeded random problem, drawn in this order: A (random_spd), m constraint rows, k selector rows.
struct RandomProblem {
  SparseMatrix A;
  int n;
  SparseMatrix H, H_O;
};
RandomProblem random_problem(int nx, int ny, int nz, int m, int k, std::mt19937& rng) {
  RandomProblem p;
  p.A = random_spd(nx, ny, nz, rng);
  p.n = static_cast<int>(p.A.rows());
  p.H = random_constraints(m, p.n, rng);
  p.H_O = random_selector(k, p.n, rng);
  return p;
}

/// SparseFactor of A with the given permutation (B = P A Pᵀ, B(k,l) = A(perm[k], perm[l])),
/// factorized by Eigen's simplicial LDLᵀ / LLᵀ without further ordering.
SparseFactor eigen_factor(const SparseMatrix& A, const std::vector<int>& perm, bool ldlt) {
  const int n = static_cast<int>(A.rows());
  std::vector<int> inv(n);
  for (int k = 0; k < n; ++k) inv[perm[k]] = k;
  Triplets t;
  for (int j = 0; j < n; ++j)
    for (SparseMatrix::InnerIterator it(A, j); it; ++it) t.emplace_back(inv[it.row()], inv[j], it.value());
  SparseMatrix B(n, n);
  B.setFromTriplets(t.begin(), t.end());

  SparseFactor f;
  f.n = n;
  f.perm = perm;
  std::vector<std::vector<std::pair<int, double>>> cols(n);
  if (ldlt) {
    Eigen::SimplicialLDLT<SparseMatrix, Eigen::Lower, Eigen::NaturalOrdering<int>> solver(B);
    EXPECT_EQ(solver.info(), Eigen::Success);
    const SparseMatrix L = solver.matrixL().nestedExpression();
    for (int j = 0; j < n; ++j)
      for (SparseMatrix::InnerIterator it(L, j); it; ++it)
        if (it.row() > j) cols[j].emplace_back(static_cast<int>(it.row()), it.value());
    const VectorX D = solver.vectorD();  // returned by value
    f.diagonal.assign(D.data(), D.data() + n);
    for (int j = 0; j < n; ++j) cols[j].insert(cols[j].begin(), {j, 1.0});
  } else {
    Eigen::SimplicialLLT<SparseMatrix, Eigen::Lower, Eigen::NaturalOrdering<int>> solver(B);
    EXPECT_EQ(solver.info(), Eigen::Success);
    const SparseMatrix L = solver.matrixL().nestedExpression();
    for (int j = 0; j < n; ++j) {
      for (SparseMatrix::InnerIterator it(L, j); it; ++it)
        if (it.row() > j) cols[j].emplace_back(static_cast<int>(it.row()), it.value());
      cols[j].insert(cols[j].begin(), {j, L.coeff(j, j)});
    }
  }
  f.col_ptr.assign(1, 0);
  f.parent.assign(n, -1);
  for (int j = 0; j < n; ++j) {
    std::sort(cols[j].begin() + 1, cols[j].end());
    if (cols[j].size() > 1) f.parent[j] = cols[j][1].first;
    for (const auto& [r, v] : cols[j]) {
      f.row_index.push_back(r);
      f.values.push_back(v);
    }
    f.col_ptr.push_back(static_cast<int>(f.row_index.size()));
  }
  return f;
}

std::vector<int> amd_permutation(const SparseMatrix& A) {
  Eigen::AMDOrdering<int> amd;
  Eigen::PermutationMatrix<Eigen::Dynamic, Eigen::Dynamic, int> P;
  amd(A.selfadjointView<Eigen::Lower>(), P);  // either P or P⁻¹: any permutation is a valid P
  return std::vector<int>(P.indices().data(), P.indices().data() + A.rows());
}

std::vector<int> random_permutation(int n, std::mt19937& rng) {
  std::vector<int> p(n);
  std::iota(p.begin(), p.end(), 0);
  std::shuffle(p.begin(), p.end(), rng);
  return p;
}

/// Reference by an independent sparse solve: Y = A⁻¹ Hᵀ, W = H Y, W_O = H_O Y.
void reference(const SparseMatrix& A, const SparseMatrix& H, const SparseMatrix& H_O, MatrixX& W, MatrixX& W_O) {
  Eigen::SimplicialLLT<SparseMatrix> llt(A);
  ASSERT_EQ(llt.info(), Eigen::Success);
  const MatrixX Y = llt.solve(MatrixX(H.transpose()));
  W = H * Y;
  W_O = H_O * Y;
}

double relative_difference(const MatrixX& a, const MatrixX& b) {
  if (a.size() == 0 && b.size() == 0) return 0.0;
  return (a - b).cwiseAbs().maxCoeff() / std::max(b.cwiseAbs().maxCoeff(), 1e-300);
}

/// `gpu` given `f` computes [H; H_O], checked against the reference W and W_O (`what` names the case).
void expect_reference(VulkanComplianceBackend& gpu, const SparseFactor& f, const SparseMatrix& H, const SparseMatrix& H_O,
                      const MatrixX& W_ref, const MatrixX& W_O_ref, const std::string& what) {
  gpu.set_factor(f);
  MatrixX W, W_O;
  gpu.compute(H, H_O, W, W_O);
  EXPECT_LE(relative_difference(W, W_ref), 1e-10) << what;
  EXPECT_LE(relative_difference(W_O, W_O_ref), 1e-10) << what;
}

class VulkanBackendTest : public ::testing::Test {
protected:
  void SetUp() override {
    bool usable = false;
    for (const auto& d : list_devices()) usable = usable || d.usable;
    if (!usable) {
      if (cpu_only()) GTEST_SKIP() << "ISONEEDLE_CPU_ONLY=1 and no usable Vulkan device: GPU test skipped";
      FAIL() << "no usable Vulkan device (fp64 + bufferDeviceAddress); set ISONEEDLE_CPU_ONLY=1 to skip GPU tests";
    }
    ContextOptions o;
    o.validation = true;
    m_context = std::make_shared<VulkanContext>(o);
    VulkanBackendOptions b;
    b.solve_workgroup_size = 32;
    m_backend = std::make_unique<VulkanComplianceBackend>(m_context, b);
  }
  void TearDown() override {
    if (!m_context) return;
    m_backend.reset();
    EXPECT_EQ(m_context->validation_error_count(), 0u) << [&] {
      std::string all;
      for (const auto& msg : m_context->validation_error_messages()) all += msg + "\n";
      return all;
    }();
  }
  std::shared_ptr<VulkanContext> m_context;
  std::unique_ptr<VulkanComplianceBackend> m_backend;
};

struct Case {
  int nx, ny, nz, m, k;
  bool ldlt;
  bool amd;
};

class VulkanBackendCases : public VulkanBackendTest, public ::testing::WithParamInterface<Case> {};

TEST_P(VulkanBackendCases, MatchesIndependentSparseReference) {
  const Case c = GetParam();
  SEEDED_RNG(rng);
  const auto [A, n, H, H_O] = random_problem(c.nx, c.ny, c.nz, c.m, c.k, rng);
  const auto perm = c.amd ? amd_permutation(A) : random_permutation(n, rng);
  m_backend->set_factor(eigen_factor(A, perm, c.ldlt));
  MatrixX W, W_O, W_ref, W_O_ref;
  m_backend->compute(H, H_O, W, W_O);
  reference(A, H, H_O, W_ref, W_O_ref);
  ASSERT_EQ(W.rows(), c.m);
  ASSERT_EQ(W.cols(), c.m);
  ASSERT_EQ(W_O.rows(), c.k);
  ASSERT_EQ(W_O.cols(), c.m);
  EXPECT_LE(relative_difference(W, W_ref), 1e-10) << "n = " << n;
  if (c.k > 0) { EXPECT_LE(relative_difference(W_O, W_O_ref), 1e-10) << "n = " << n; }
  EXPECT_EQ(W, W.transpose()) << "W must be exactly symmetric";
  EXPECT_TRUE(std::isfinite(m_backend->stats().gpu_time_ms));
  EXPECT_GE(m_backend->stats().gpu_time_ms, 0.0);
}

INSTANTIATE_TEST_SUITE_P(RandomSpd, VulkanBackendCases,
                         ::testing::Values(Case{3, 3, 3, 5, 2, true, false}, Case{3, 3, 3, 5, 2, false, false},
                                           Case{6, 6, 6, 40, 8, true, true}, Case{6, 6, 6, 40, 8, false, true},
                                           Case{9, 9, 8, 100, 20, true, true}, Case{9, 9, 8, 100, 20, false, true}),
                         [](const auto& info) {
                           const Case& c = info.param;
                           return "n" + std::to_string(3 * c.nx * c.ny * c.nz) + "_m" + std::to_string(c.m) + "_k" +
                                  std::to_string(c.k) + (c.ldlt ? "_ldlt" : "_llt") + (c.amd ? "_amd" : "_random");
                         });

TEST_F(VulkanBackendTest, NameNamesTheDevice) {
  EXPECT_EQ(m_backend->name(), "vulkan (" + m_context->device_info().name + ")");
}

TEST_F(VulkanBackendTest, ReusesBuffersAndPatternWhenOnlyValuesChange) {
  SEEDED_RNG(rng);
  const SparseMatrix A = random_spd(5, 5, 4, rng);
  const int n = static_cast<int>(A.rows());
  SparseMatrix H = random_constraints(12, n, rng);
  const SparseMatrix H_O = random_selector(3, n, rng);
  const auto perm = amd_permutation(A);
  MatrixX W, W_O, W_ref, W_O_ref;
  m_backend->set_factor(eigen_factor(A, perm, true));
  m_backend->compute(H, H_O, W, W_O);
  const std::size_t allocations = m_backend->stats().buffer_allocations;
  const std::size_t analyses = m_backend->stats().pattern_analyses;
  EXPECT_EQ(analyses, 1u);

  // Next step: new values, same patterns.
  const SparseMatrix A2 = 2.0 * A;
  for (int p = 0; p < H.nonZeros(); ++p) H.valuePtr()[p] *= 1.0 + 0.1 * std::sin(p);
  m_backend->set_factor(eigen_factor(A2, perm, true));
  m_backend->compute(H, H_O, W, W_O);
  reference(A2, H, H_O, W_ref, W_O_ref);
  EXPECT_LE(relative_difference(W, W_ref), 1e-10);
  EXPECT_LE(relative_difference(W_O, W_O_ref), 1e-10);
  EXPECT_EQ(m_backend->stats().buffer_allocations, allocations) << "equal sizes must allocate nothing";
  EXPECT_EQ(m_backend->stats().pattern_analyses, analyses);
  EXPECT_EQ(m_backend->stats().analysis_time_ms, 0.0) << "no analysis, no analysis time";

  // A new constraint set (pattern change, fewer rows): analysed again. Its solve schedule may need
  // longer task tables than the first (they grow); going back to the first pattern then
  // allocates nothing, since buffers only grow.
  const SparseMatrix H3 = random_constraints(8, n, rng);
  m_backend->compute(H3, H_O, W, W_O);
  reference(A2, H3, H_O, W_ref, W_O_ref);
  EXPECT_LE(relative_difference(W, W_ref), 1e-10);
  EXPECT_LE(relative_difference(W_O, W_O_ref), 1e-10);
  EXPECT_EQ(m_backend->stats().pattern_analyses, analyses + 1);
  EXPECT_GT(m_backend->stats().analysis_time_ms, 0.0) << "the new rows' analysis is timed";
  const std::size_t grown = m_backend->stats().buffer_allocations;
  m_backend->compute(H, H_O, W, W_O);
  reference(A2, H, H_O, W_ref, W_O_ref);
  EXPECT_LE(relative_difference(W, W_ref), 1e-10);
  EXPECT_EQ(m_backend->stats().pattern_analyses, analyses + 2);
  EXPECT_EQ(m_backend->stats().buffer_allocations, grown) << "a pattern that fitted before must allocate nothing";
}

/// Many independent 3-DOF blocks, each coupled to one last block (an arrow matrix): with the
/// natural ordering every block is a leaf panel of the elimination tree, and all their updates land
/// on the rows of the root panel. The solve has two levels; the leaves' updates form ONE task per
/// column chunk, which applies them one after the other (docs/gpu.md "The algorithm"). Checked for
/// both column orders (docs/gpu.md "The level schedule", step 0): the rows as given, and the rows of H and of H_O
/// each sorted by their lowest DOF (the factor's ordering is the identity here).
TEST_F(VulkanBackendTest, SiblingPanelsUpdatingTheSameRowsTakeTurns) {
  SEEDED_RNG(rng);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  const int leaves = 40;
  const int n = 3 * (leaves + 1);
  const int root = 3 * leaves;
  Triplets t;
  VectorX row_sum = VectorX::Zero(n);
  auto couple = [&](int a, int b) {
    const double v = u(rng);
    t.emplace_back(a, b, v);
    t.emplace_back(b, a, v);
    row_sum[a] += std::abs(v);
    row_sum[b] += std::abs(v);
  };
  for (int block = 0; block <= leaves; ++block)
    for (int r = 0; r < 3; ++r) {
      for (int c = r + 1; c < 3; ++c) couple(3 * block + r, 3 * block + c);
      if (block < leaves)
        for (int c = 0; c < 3; ++c) couple(3 * block + r, root + c);
    }
  for (int i = 0; i < n; ++i) t.emplace_back(i, i, row_sum[i] + 1.0);
  SparseMatrix A(n, n);
  A.setFromTriplets(t.begin(), t.end());
  const std::vector<int> identity = natural_order(n);
  const SparseMatrix H = random_constraints(30, n, rng);
  const SparseMatrix H_O = random_selector(5, n, rng);
  // Rows of [H; H_O]: their DOFs and lowest DOF.
  std::vector<std::vector<int>> dofs(35);
  for (int row = 0; row < 35; ++row) {
    const SparseMatrix& M = row < 30 ? H : H_O;
    for (int dof = 0; dof < n; ++dof)
      if (M.coeff(row < 30 ? row : row - 30, dof) != 0.0) dofs[row].push_back(dof);
  }
  auto lowest = [&](int row) { return dofs[row].empty() ? n : dofs[row].front(); };
  MatrixX W_ref, W_O_ref;
  reference(A, H, H_O, W_ref, W_O_ref);
  for (const SolveColumnOrder order : {SolveColumnOrder::given, SolveColumnOrder::tree}) {
    const char* name = order == SolveColumnOrder::tree ? "tree order" : "given order";
    std::vector<int> row_at(35);  // column → row
    std::iota(row_at.begin(), row_at.end(), 0);
    if (order == SolveColumnOrder::tree) {
      auto by_lowest = [&](int a, int b) { return lowest(a) < lowest(b); };
      std::stable_sort(row_at.begin(), row_at.begin() + 30, by_lowest);
      std::stable_sort(row_at.begin() + 30, row_at.end(), by_lowest);
    }
    VulkanBackendOptions o;
    o.column_order = order;
    VulkanComplianceBackend gpu(m_context, o);
    for (const bool ldlt : {true, false}) {
      gpu.set_factor(eigen_factor(A, identity, ldlt));
      MatrixX W, W_O;
      gpu.compute(H, H_O, W, W_O);
      EXPECT_LE(relative_difference(W, W_ref), 1e-10) << name << (ldlt ? ", LDLt" : ", LLt");
      EXPECT_LE(relative_difference(W_O, W_O_ref), 1e-10) << name << (ldlt ? ", LDLt" : ", LLt");
      // The last block's pattern nests into the root's: the two form one panel (a supernode).
      EXPECT_EQ(gpu.stats().panels, static_cast<std::size_t>(leaves));
      EXPECT_EQ(gpu.stats().schedule.levels, 2u);
      ASSERT_GT(gpu.stats().schedule.active_panels, 10u);
      // 35 columns in chunks of w (8 where the device's shared memory holds them). Per chunk,
      // level 0: one diagonal task per leaf panel its rows touch and ONE update task (those
      // leaves → the root); level 1: the root's diagonal task. Leaf panel b holds the DOFs of
      // block b (b < leaves - 1).
      const int w = static_cast<int>(gpu.stats().task_columns);
      std::size_t expected = 0, most_touched = 0;
      std::uint64_t expected_bytes = 0;
      for (int chunk = 0; chunk * w < 35; ++chunk) {
        std::vector<bool> leaf(leaves - 1, false);
        for (int c = w * chunk; c < std::min(w * chunk + w, 35); ++c)
          for (const int dof : dofs[row_at[c]])
            if (dof / 3 < leaves - 1) leaf[dof / 3] = true;
        const auto touched = static_cast<std::size_t>(std::count(leaf.begin(), leaf.end(), true));
        expected += touched + (touched > 0 ? 1 : 0) + 1;
        most_touched = std::max(most_touched, touched);
        // Bytes (solve_bytes()): a leaf's diagonal pair reads its 6 entries of Q, its 32 bytes and
        // y, writes x; its update pair reads 3 × 3 entries of Q, its 32 bytes and y, and reads and
        // writes y on the root panel's 3 rows it hits (with their indices); the root panel (the
        // last block and the root, 6 columns) reads 21 entries.
        const std::uint64_t nc = std::min(w, 35 - w * chunk);
        const std::uint64_t leaf_diagonal = 8 * 6 + 32 + 8 * 3 * nc + 8 * 3 * nc;
        const std::uint64_t leaf_update = 8 * 9 + 32 + 8 * 3 * nc + 4 * 3 + 16 * 3 * nc;
        const std::uint64_t root_diagonal = 8 * 21 + 32 + 8 * 6 * nc + 8 * 6 * nc;
        expected_bytes += touched * (leaf_diagonal + leaf_update) + root_diagonal;
      }
      EXPECT_EQ(gpu.stats().schedule.tasks, expected) << name;
      EXPECT_EQ(gpu.stats().schedule.bytes, expected_bytes) << name;
      // The critical path: level 0's longest task is the update task of the chunk touching the most
      // leaves, its pairs (3 columns each) one after the other; level 1 the root panel's last row (6).
      EXPECT_EQ(gpu.stats().schedule.critical_path, 3 * most_touched + 6) << name;
      const std::vector<isoneedle::SolveLevel> levels = gpu.stats().schedule.levels_detail;
      ASSERT_EQ(levels.size(), 2u) << name;
      EXPECT_EQ(levels[0].chain, 3 * most_touched) << name;
      EXPECT_EQ(levels[0].pairs, most_touched) << name << ": one pair per leaf it updates from";
      EXPECT_EQ(levels[1].chain, 6u) << name;
      EXPECT_EQ(levels[1].pairs, 1u) << name;
      EXPECT_EQ(levels[0].tasks + levels[1].tasks, expected) << name;
      // With one dispatch the root waits for the longest update task all the same.
      EXPECT_EQ(gpu.stats().schedule.dataflow_critical_path, 3 * most_touched + 6) << name;
    }
  }
}

/// The column chunk of a solve task changes how the work is cut, not the result: 1 column, an
/// odd 3, and 32 (clamped to what the device's shared memory holds).
TEST_F(VulkanBackendTest, TaskColumnsCutTheWorkNotTheResult) {
  SEEDED_RNG(rng);
  const auto [A, n, H, H_O] = random_problem(6, 5, 5, 23, 4, rng);
  const SparseFactor f = eigen_factor(A, amd_permutation(A), false);
  MatrixX W_ref, W_O_ref;
  reference(A, H, H_O, W_ref, W_O_ref);
  std::size_t tasks_of_one = 0;
  std::uint64_t bytes_of_one = 0;
  for (const std::uint32_t columns : {1u, 3u, 32u}) {
    VulkanBackendOptions o;
    o.solve_task_columns = columns;
    VulkanComplianceBackend gpu(m_context, o);
    EXPECT_GE(gpu.stats().task_columns, 1u);
    EXPECT_LE(gpu.stats().task_columns, columns);
    expect_reference(gpu, f, H, H_O, W_ref, W_O_ref, std::to_string(columns) + " columns per task");
    if (columns == 1u) {
      tasks_of_one = gpu.stats().schedule.tasks;
      bytes_of_one = gpu.stats().schedule.bytes;
    } else {
      EXPECT_LT(gpu.stats().schedule.tasks, tasks_of_one) << "wider chunks must mean fewer tasks";
      EXPECT_LT(gpu.stats().schedule.bytes, bytes_of_one) << "and each panel read for fewer chunks";
    }
  }
}

/// Splitting a row's panel columns over 1, 3 or 8 invocations (each sums every parts-th column,
/// part 0 adds the others in order) gives the same W; the schedule and its traffic do not change;
/// nor does adding the parts' sums in rounds of a few columns.
TEST_F(VulkanBackendTest, SolvePartsSplitTheRowsNotTheResult) {
  SEEDED_RNG(rng);
  const auto [A, n, H, H_O] = random_problem(6, 5, 5, 23, 4, rng);
  const SparseFactor f = eigen_factor(A, amd_permutation(A), true);
  MatrixX W_ref, W_O_ref;
  reference(A, H, H_O, W_ref, W_O_ref);
  std::size_t tasks_of_one = 0;
  std::uint64_t bytes_of_one = 0;
  for (const std::uint32_t parts : {1u, 3u, 8u}) {
    VulkanBackendOptions o;
    o.solve_parts = parts;
    o.solve_task_columns = 2;  // fits every device's shared memory with 8 parts
    VulkanComplianceBackend gpu(m_context, o);
    EXPECT_EQ(gpu.stats().parts, parts);
    EXPECT_EQ(gpu.stats().task_columns, 2u);
    expect_reference(gpu, f, H, H_O, W_ref, W_O_ref, std::to_string(parts) + " parts");
    if (parts == 1u) {
      tasks_of_one = gpu.stats().schedule.tasks;
      bytes_of_one = gpu.stats().schedule.bytes;
    } else {
      EXPECT_EQ(gpu.stats().schedule.tasks, tasks_of_one) << parts << " parts";
      EXPECT_EQ(gpu.stats().schedule.bytes, bytes_of_one) << parts << " parts";
    }
  }
  // Many columns with 8 parts: their sums no longer fit beside y at once and go through shared
  // memory in rounds of fewer columns.
  VulkanBackendOptions o;
  o.solve_parts = 8;
  o.solve_task_columns = 32;
  VulkanComplianceBackend gpu(m_context, o);
  EXPECT_EQ(gpu.stats().parts, 8u);
  EXPECT_GE(gpu.stats().task_columns, 8u) << "the least shared memory (16 KiB) holds 8 columns of y beside a round";
  EXPECT_LT(gpu.stats().reduction_columns, gpu.stats().task_columns);
  EXPECT_GE(gpu.stats().reduction_columns, 1u);
  expect_reference(gpu, f, H, H_O, W_ref, W_O_ref, "8 parts, reduction in rounds");
  // Rows cut into 16 so that 32 parts fit a workgroup (512 invocations); more are clamped.
  o.solve_task_rows = 16;
  o.solve_parts = 32;
  o.solve_task_columns = 5;
  VulkanComplianceBackend narrow(m_context, o);
  EXPECT_EQ(narrow.stats().parts, 32u);
  expect_reference(narrow, f, H, H_O, W_ref, W_O_ref, "32 parts of 16 rows");
  o.solve_parts = 99;
  EXPECT_EQ(VulkanComplianceBackend(m_context, o).stats().parts, 32u) << "at most 32 parts";
}

/// The automatic schedule is one dispatch on a GPU and one per level on a CPU device (lavapipe) or
/// with level timestamps, which need a dispatch per level.
TEST_F(VulkanBackendTest, AutomaticScheduleIsOneDispatchOnAGpuOnly) {
  const bool gpu_device = m_context->device_info().type != "cpu";
  VulkanBackendOptions o;
  EXPECT_EQ(o.solve_schedule, SolveSchedule::automatic);
  EXPECT_EQ(VulkanComplianceBackend(m_context, o).stats().dataflow, gpu_device) << m_context->device_info().type;
  o.time_levels = true;
  EXPECT_FALSE(VulkanComplianceBackend(m_context, o).stats().dataflow);
  o.solve_schedule = SolveSchedule::dataflow;
  EXPECT_TRUE(VulkanComplianceBackend(m_context, o).stats().dataflow) << "asked for";
  o.time_levels = false;
  o.solve_schedule = SolveSchedule::levels;
  EXPECT_FALSE(VulkanComplianceBackend(m_context, o).stats().dataflow);
}

/// Every level in one dispatch (SolveSchedule::dataflow): tasks wait on counters instead of a barrier per
/// level, and updates of the same rows keep their level order, so W is the same to the bit as the
/// level-by-level solve's, with rows cut into small blocks (many tasks per target panel and level),
/// with parts and with 1 or 3 columns per task; its counted chain is never longer.
TEST_F(VulkanBackendTest, DataflowSolveGivesTheSameBits) {
  SEEDED_RNG(rng);
  const auto [A, n, H, H_O] = random_problem(7, 6, 5, 31, 6, rng);
  MatrixX W_ref, W_O_ref;
  reference(A, H, H_O, W_ref, W_O_ref);
  for (const bool ldlt : {true, false}) {
    const SparseFactor f = eigen_factor(A, amd_permutation(A), ldlt);
    for (const auto& [rows, parts, columns] : {std::tuple{128u, 1u, 3u}, std::tuple{8u, 1u, 1u}, std::tuple{8u, 3u, 3u}}) {
      const std::string what = std::to_string(rows) + " task rows, " + std::to_string(parts) + " parts, " +
                               std::to_string(columns) + " columns" + (ldlt ? ", LDLt" : ", LLt");
      MatrixX W[2], W_O[2];
      std::uint64_t paths[2][2] = {};
      for (const bool dataflow : {false, true}) {
        VulkanBackendOptions o;
        o.solve_task_rows = rows;
        o.solve_parts = parts;
        o.solve_task_columns = columns;
        o.solve_schedule = dataflow ? SolveSchedule::dataflow : SolveSchedule::levels;
        VulkanComplianceBackend gpu(m_context, o);
        EXPECT_EQ(gpu.stats().dataflow, dataflow);
        expect_reference(gpu, f, H, H_O, W_ref, W_O_ref, what);
        // The counters restart every call. llvmpipe may suspend a thread for a time slice while a
        // task of another waits on it, which then runs out of polls and the call solves by levels
        // (the same bits): of ten calls at least one must have run in one dispatch.
        const std::size_t before = gpu.stats().dataflow_fallbacks;
        std::size_t calls = 0;
        do {
          gpu.compute(H, H_O, W[dataflow], W_O[dataflow]);
          ++calls;
        } while (calls < 10 && gpu.stats().dataflow_fallbacks - before == calls);
        EXPECT_LT(gpu.stats().dataflow_fallbacks - before, calls) << what << (dataflow ? "" : ": never by levels");
        EXPECT_LE(relative_difference(W[dataflow], W_ref), 1e-10) << what;
        paths[dataflow][0] = gpu.stats().schedule.critical_path;
        paths[dataflow][1] = gpu.stats().schedule.dataflow_critical_path;
        ASSERT_GT(gpu.stats().schedule.levels, 2u) << what;
      }
      EXPECT_TRUE((W[0].array() == W[1].array()).all()) << what << ": max diff " << (W[0] - W[1]).cwiseAbs().maxCoeff();
      EXPECT_TRUE((W_O[0].array() == W_O[1].array()).all()) << what;
      EXPECT_EQ(paths[0][0], paths[1][0]) << what << ": the schedule does not depend on the option";
      EXPECT_EQ(paths[0][1], paths[1][1]) << what;
      EXPECT_LE(paths[0][1], paths[0][0]) << what;
      EXPECT_GT(paths[0][1], 0u) << what;
    }
  }
}

/// Q loaded into registers before a pair's waits (solve_prefetch_columns) sums the same entries in
/// the same order as the loads after them: the same bits, by levels and in one dispatch, with 8
/// parts (16 entries per invocation) and 4 (32, the most kept in registers). It applies to a
/// compute() with at most that many columns m + k; with fewer parts, never.
TEST_F(VulkanBackendTest, PrefetchGivesTheSameBits) {
  SEEDED_RNG(rng);
  const auto [A, n, H, H_O] = random_problem(7, 6, 5, 31, 6, rng);
  const auto columns = static_cast<std::uint32_t>(H.rows() + H_O.rows());
  MatrixX W_ref, W_O_ref;
  reference(A, H, H_O, W_ref, W_O_ref);
  const SparseFactor f = eigen_factor(A, amd_permutation(A), true);
  for (const auto& [parts, rows] : {std::pair{8u, 16u}, std::pair{4u, 8u}}) {
    for (const SolveSchedule schedule : {SolveSchedule::levels, SolveSchedule::dataflow}) {
      const std::string what = std::to_string(parts) + " parts, " + std::to_string(rows) + " task rows" +
                               (schedule == SolveSchedule::dataflow ? ", one dispatch" : ", by levels");
      MatrixX W[2], W_O[2];
      for (const bool prefetch : {false, true}) {
        VulkanBackendOptions o;
        o.solve_parts = parts;
        o.solve_task_rows = rows;
        o.solve_schedule = schedule;
        o.solve_prefetch_columns = prefetch ? columns : columns - 1;
        VulkanComplianceBackend gpu(m_context, o);
        ASSERT_EQ(gpu.stats().parts, parts) << what;
        expect_reference(gpu, f, H, H_O, W_ref, W_O_ref, what);
        gpu.compute(H, H_O, W[prefetch], W_O[prefetch]);
        EXPECT_EQ(gpu.stats().prefetched, prefetch) << what << ", " << columns << " columns";
      }
      EXPECT_TRUE((W[0].array() == W[1].array()).all()) << what << ": max diff " << (W[0] - W[1]).cwiseAbs().maxCoeff();
      EXPECT_TRUE((W_O[0].array() == W_O[1].array()).all()) << what;
    }
  }
  VulkanBackendOptions o;
  EXPECT_EQ(o.solve_prefetch_columns, 40u);
  o.solve_prefetch_columns = 1000;
  o.solve_parts = 3;  // 43 entries of a 128-wide panel's row per invocation: more than registers keep
  VulkanComplianceBackend gpu(m_context, o);
  gpu.set_factor(f);
  MatrixX W, W_O;
  gpu.compute(H, H_O, W, W_O);
  EXPECT_FALSE(gpu.stats().prefetched);
  EXPECT_LE(relative_difference(W, W_ref), 1e-10);
}

/// With time_levels, a compute() reports one time per level of its solve, which together fit in
/// the solve's own time; without it, none.
TEST_F(VulkanBackendTest, LevelTimesCoverTheSolveLevels) {
  SEEDED_RNG(rng);
  const auto [A, n, H, H_O] = random_problem(6, 6, 5, 30, 6, rng);
  const SparseFactor f = eigen_factor(A, amd_permutation(A), true);
  MatrixX W, W_O;
  m_backend->set_factor(f);
  m_backend->compute(H, H_O, W, W_O);
  EXPECT_TRUE(m_backend->stats().level_times_ms.empty()) << "time_levels is off by default";
  VulkanBackendOptions o;
  o.time_levels = true;
  VulkanComplianceBackend gpu(m_context, o);
  gpu.set_factor(f);
  gpu.compute(H, H_O, W, W_O);
  const std::vector<double> levels = gpu.stats().level_times_ms;
  ASSERT_GT(gpu.stats().schedule.levels, 1u);
  EXPECT_EQ(gpu.stats().schedule.levels_detail.size(), gpu.stats().schedule.levels);
  std::size_t tasks = 0;
  std::uint64_t chain = 0;
  for (const isoneedle::SolveLevel& l : gpu.stats().schedule.levels_detail) {
    EXPECT_GE(l.tasks, 1u);
    EXPECT_GE(l.pairs, 1u) << "the critical task holds at least one pair";
    tasks += l.tasks;
    chain += l.chain;
  }
  EXPECT_EQ(tasks, gpu.stats().schedule.tasks);
  EXPECT_EQ(chain, gpu.stats().schedule.critical_path) << "the levels' chains make the critical path";
  if (!std::isfinite(gpu.stats().solve_time_ms)) {
    EXPECT_TRUE(levels.empty()) << "a queue without timestamps times no level";
    return;
  }
  ASSERT_EQ(levels.size(), gpu.stats().schedule.levels);
  double sum = 0.0;
  for (const double t : levels) {
    EXPECT_TRUE(std::isfinite(t) && t >= 0.0) << t;
    sum += t;
  }
  EXPECT_LE(sum, gpu.stats().solve_time_ms * (1.0 + 1e-9)) << "the levels lie inside the solve";
}

/// The correction dx = A⁻¹ Hᵀ λ (Algorithm 1 lines 15–17) from the X that compute() left on the
/// device, against an independent sparse solve, for both factor kinds; and its call order.
TEST_F(VulkanBackendTest, CorrectionMatchesTheFullSolve) {
  SEEDED_RNG(rng);
  const auto [A, n, H, H_O] = random_problem(6, 6, 5, 30, 6, rng);
  std::normal_distribution<double> g;
  VectorX lambda(30);
  for (Index i = 0; i < lambda.size(); ++i) lambda[i] = g(rng);
  Eigen::SimplicialLLT<SparseMatrix> llt(A);
  ASSERT_EQ(llt.info(), Eigen::Success);
  const VectorX expected = llt.solve(VectorX(H.transpose() * lambda));
  VectorX dx;
  EXPECT_THROW(m_backend->device_correction(lambda, dx), ContractViolation) << "no compute() yet";
  for (const bool ldlt : {true, false}) {
    m_backend->set_factor(eigen_factor(A, amd_permutation(A), ldlt));
    EXPECT_THROW(m_backend->device_correction(lambda, dx), ContractViolation) << "a new factor without compute()";
    MatrixX W, W_O;
    m_backend->compute(H, H_O, W, W_O);
    m_backend->device_correction(lambda, dx);
    ASSERT_EQ(dx.size(), n);
    EXPECT_LE((dx - expected).cwiseAbs().maxCoeff() / expected.cwiseAbs().maxCoeff(), 1e-10) << (ldlt ? "LDLt" : "LLt");
    EXPECT_GT((dx.array() != 0.0).count(), n / 2) << "the correction reaches the whole object";
    EXPECT_TRUE(std::isfinite(m_backend->stats().correction_time_ms));
    EXPECT_THROW(m_backend->device_correction(VectorX::Ones(29), dx), ContractViolation) << "one λ per row of H";
  }
}

/// The step's correction (ComplianceBackend::correction) runs on the device from the factor size
/// up that the options name, else declines (the caller solves on the CPU), and never without X.
TEST_F(VulkanBackendTest, TheStepsCorrectionRunsOnTheDeviceFromItsThresholdUp) {
  SEEDED_RNG(rng);
  const auto [A, n, H, H_O] = random_problem(6, 6, 5, 30, 6, rng);
  const SparseFactor f = eigen_factor(A, amd_permutation(A), true);
  const VectorX lambda = VectorX::LinSpaced(30, -1.0, 2.0);
  Eigen::SimplicialLLT<SparseMatrix> llt(A);
  const VectorX expected = llt.solve(VectorX(H.transpose() * lambda));
  for (const std::size_t threshold : {std::size_t{0}, f.values.size(), f.values.size() + 1}) {
    VulkanBackendOptions o;
    o.correction_min_factor_nonzeros = threshold;
    VulkanComplianceBackend gpu(m_context, o);
    gpu.set_factor(f);
    VectorX dx = VectorX::Constant(n, 7.0);
    EXPECT_FALSE(gpu.correction(lambda, dx)) << "no compute() on this factor yet";
    MatrixX W, W_O;
    gpu.compute(H, H_O, W, W_O);
    const bool on_device = threshold <= f.values.size();
    EXPECT_EQ(gpu.correction(lambda, dx), on_device) << "threshold " << threshold;
    if (on_device) EXPECT_LE((dx - expected).cwiseAbs().maxCoeff() / expected.cwiseAbs().maxCoeff(), 1e-10);
    else EXPECT_TRUE((dx.array() == 7.0).all()) << "a declined correction leaves dx alone";
    EXPECT_FALSE(gpu.correction(VectorX::Ones(29), dx)) << "λ of another H: declined, not solved";
  }
  // The two halves: a finish needs its begin; a begun correction that is not finished is waited
  // for by the next call, and then cannot be finished.
  VulkanBackendOptions o;
  o.correction_min_factor_nonzeros = 0;
  VulkanComplianceBackend gpu(m_context, o);
  gpu.set_factor(f);
  MatrixX W, W_O;
  gpu.compute(H, H_O, W, W_O);
  VectorX dx;
  EXPECT_THROW(gpu.finish_correction(dx), ContractViolation);
  ASSERT_TRUE(gpu.begin_correction(lambda));
  gpu.compute(H, H_O, W, W_O);
  EXPECT_THROW(gpu.finish_correction(dx), ContractViolation) << "abandoned by the compute() after it";
  ASSERT_TRUE(gpu.begin_correction(lambda));
  ASSERT_TRUE(gpu.finish_correction(dx));
  EXPECT_LE((dx - expected).cwiseAbs().maxCoeff() / expected.cwiseAbs().maxCoeff(), 1e-10);
}

TEST_F(VulkanBackendTest, HandlesNoObjectivesAndEmptyConstraintRows) {
  SEEDED_RNG(rng);
  const SparseMatrix A = random_spd(4, 3, 3, rng);
  const int n = static_cast<int>(A.rows());
  SparseMatrix H = random_constraints(6, n, rng);
  H.prune([](Index row, Index, double) { return row != 2; });  // row 2 couples nothing
  const SparseMatrix H_O(0, n);
  m_backend->set_factor(eigen_factor(A, amd_permutation(A), false));
  MatrixX W, W_O, W_ref, W_O_ref;
  m_backend->compute(H, H_O, W, W_O);
  reference(A, H, H_O, W_ref, W_O_ref);
  EXPECT_EQ(W_O.rows(), 0);
  EXPECT_EQ(W_O.cols(), 6);
  EXPECT_LE(relative_difference(W, W_ref), 1e-10);
  EXPECT_EQ(W.row(2).cwiseAbs().maxCoeff(), 0.0);
}

TEST_F(VulkanBackendTest, RejectsMalformedFactorAndCallOrder) {
  const SparseMatrix H(1, 3);
  MatrixX W, W_O;
  EXPECT_THROW(m_backend->compute(H, SparseMatrix(0, 3), W, W_O), ContractViolation);
  SparseFactor f;
  f.n = 2;
  f.perm = {0, 1};
  f.col_ptr = {0, 2, 3};
  f.row_index = {1, 0, 1};  // column 0 does not start with its diagonal
  f.values = {0.5, 1.0, 1.0};
  f.parent = {1, -1};
  EXPECT_THROW(m_backend->set_factor(f), InputError);
  f.row_index = {0, 1, 1};
  f.perm = {0, 0};
  EXPECT_THROW(m_backend->set_factor(f), InputError);
}

/// Exactly equal, entry by entry (the same bits up to the sign of zero).
bool same_bits(const MatrixX& a, const MatrixX& b) {
  return a.rows() == b.rows() && a.cols() == b.cols() && (a.array() == b.array()).all();
}
bool same_bits(const VectorX& a, const VectorX& b) { return a.size() == b.size() && (a.array() == b.array()).all(); }

/// Three objects on one device (different factors, sizes, LDLᵀ and LLᵀ, the level and the
/// one-dispatch schedules, with and without objectives) and a CPU object among them: one
/// compute_compliance() gives every object's W and W_O to the bit of its own compute(), in one
/// submission for the three; again with the patterns cached, and with the fallback decorator.
TEST_F(VulkanBackendTest, OneBatchGivesThePerObjectBitsInOneSubmission) {
  SEEDED_RNG(rng);
  std::vector<RandomProblem> problems;
  problems.push_back(random_problem(4, 4, 3, 12, 5, rng));
  problems.push_back(random_problem(3, 5, 4, 9, 0, rng));
  problems.push_back(random_problem(5, 3, 3, 14, 3, rng));
  problems.push_back(random_problem(3, 3, 3, 6, 2, rng));  // the CPU object
  std::vector<SparseFactor> factors{eigen_factor(problems[0].A, amd_permutation(problems[0].A), true),
                                    eigen_factor(problems[1].A, natural_order(problems[1].n), false),
                                    eigen_factor(problems[2].A, random_permutation(problems[2].n, rng), true),
                                    eigen_factor(problems[3].A, amd_permutation(problems[3].A), true)};
  auto options = [](int o) {
    VulkanBackendOptions b;
    b.solve_workgroup_size = 32;
    if (o == 2) b.solve_schedule = SolveSchedule::dataflow;
    return b;
  };
  // Per object, one call each; the corrections too.
  std::vector<MatrixX> W(4), W_O(4);
  std::vector<VectorX> lambda(4), dx(4);
  for (int o = 0; o < 4; ++o) lambda[o] = VectorX::LinSpaced(problems[o].H.rows(), -1.0, 1.0 + o);
  for (int o = 0; o < 3; ++o) {
    VulkanComplianceBackend alone(m_context, options(o));
    alone.set_factor(factors[o]);
    alone.compute(problems[o].H, problems[o].H_O, W[o], W_O[o]);
    ASSERT_TRUE(alone.correction(lambda[o], dx[o]));
  }
  CpuComplianceBackend cpu_alone(factors[3]);
  cpu_alone.compute(problems[3].H, problems[3].H_O, W[3], W_O[3]);

  for (const bool decorated : {false, true}) {
    std::vector<std::unique_ptr<ComplianceBackend>> backends;
    for (int o = 0; o < 3; ++o) {
      auto vulkan = std::make_unique<VulkanComplianceBackend>(m_context, options(o));
      if (decorated)
        backends.push_back(std::make_unique<FallbackComplianceBackend>(std::move(vulkan), std::make_unique<CpuComplianceBackend>()));
      else
        backends.push_back(std::move(vulkan));
    }
    backends.insert(backends.begin() + 1, std::make_unique<CpuComplianceBackend>());  // objects: gpu, cpu, gpu, gpu
    const int object_of[4] = {0, 3, 1, 2};
    for (int b = 0; b < 4; ++b) backends[b]->set_factor(factors[object_of[b]]);
    for (int round = 0; round < 2; ++round) {  // the second with the rows' patterns cached
      std::vector<MatrixX> BW(4), BW_O(4);
      std::vector<ComplianceJob> jobs;
      for (int b = 0; b < 4; ++b) {
        const int o = object_of[b];
        jobs.push_back({backends[b].get(), &problems[o].H, &problems[o].H_O, &BW[o], &BW_O[o]});
      }
      const std::uint64_t before = m_context->submission_count();
      compute_compliance(jobs);
      EXPECT_EQ(m_context->submission_count() - before, 1u) << "one submission for the three Vulkan objects";
      for (int o = 0; o < 4; ++o) {
        EXPECT_TRUE(same_bits(BW[o], W[o])) << "W of object " << o << (decorated ? " (fallback decorator)" : "");
        EXPECT_TRUE(same_bits(BW_O[o], W_O[o])) << "W_O of object " << o << (decorated ? " (fallback decorator)" : "");
      }
      // The corrections: the three Vulkan objects' in one submission, the same bits as alone; the
      // CPU backend declines.
      std::vector<CorrectionJob> corrections;
      for (int b = 0; b < 4; ++b) corrections.push_back({backends[b].get(), &lambda[object_of[b]], b});
      const std::uint64_t before_corrections = m_context->submission_count();
      begin_corrections(corrections);
      EXPECT_EQ(m_context->submission_count() - before_corrections, 1u) << "one submission for the three corrections";
      for (const CorrectionJob& job : corrections) {
        const int o = object_of[job.object];
        EXPECT_EQ(job.begun, o != 3) << "object " << o;
        if (!job.begun) continue;
        VectorX batched;
        ASSERT_TRUE(backends[job.object]->finish_correction(batched));
        EXPECT_TRUE(same_bits(batched, dx[o])) << "dx of object " << o << (decorated ? " (fallback decorator)" : "");
      }
    }
    if (decorated) {
      for (int b : {0, 2, 3}) EXPECT_FALSE(static_cast<FallbackComplianceBackend&>(*backends[b]).fell_back());
    }
  }
}

/// The backends of one context with the same kernel shape share one set of pipelines; a shape of
/// their own (another task width) makes a second set, and both compute the same W to the bit.
TEST_F(VulkanBackendTest, BackendsOfOneShapeShareTheContextsPipelines) {
  SEEDED_RNG(rng);
  const auto [A, n, H, H_O] = random_problem(4, 4, 3, 10, 2, rng);
  const SparseFactor f = eigen_factor(A, amd_permutation(A), true);
  VulkanBackendOptions same;
  same.solve_workgroup_size = 32;  // the fixture's
  VulkanComplianceBackend second(m_context, same);
  EXPECT_EQ(m_context->compliance_pipeline_sets(), 1u);
  VulkanBackendOptions other = same;
  other.solve_task_columns = 1;
  VulkanComplianceBackend third(m_context, other);
  EXPECT_EQ(m_context->compliance_pipeline_sets(), 2u);
  MatrixX W1, W_O1, W2, W_O2, W3, W_O3;
  for (VulkanComplianceBackend* b : {m_backend.get(), &second, &third}) b->set_factor(f);
  m_backend->compute(H, H_O, W1, W_O1);
  second.compute(H, H_O, W2, W_O2);
  third.compute(H, H_O, W3, W_O3);
  EXPECT_TRUE(same_bits(W1, W2) && same_bits(W_O1, W_O2));
  EXPECT_TRUE(same_bits(W1, W3) && same_bits(W_O1, W_O3));
  EXPECT_EQ(second.stats().task_columns, m_backend->stats().task_columns);
  EXPECT_EQ(third.stats().task_columns, 1u);
}

/// A batch whose submission fails (an injected fence timeout on one of its backends) moves every
/// object of it to the CPU fallback, which computes the step's W and W_O all the same.
TEST_F(VulkanBackendTest, AFailedBatchFallsBackForEveryObjectOfIt) {
  SEEDED_RNG(rng);
  const RandomProblem p = random_problem(4, 4, 3, 10, 2, rng), q = random_problem(3, 4, 3, 8, 1, rng);
  const SparseFactor fp = eigen_factor(p.A, amd_permutation(p.A), true), fq = eigen_factor(q.A, amd_permutation(q.A), false);
  auto vp = std::make_unique<VulkanComplianceBackend>(m_context), vq = std::make_unique<VulkanComplianceBackend>(m_context);
  vq->inject_fault_for_test(InjectedFault::fence_timeout);
  FallbackComplianceBackend bp(std::move(vp), std::make_unique<CpuComplianceBackend>());
  FallbackComplianceBackend bq(std::move(vq), std::make_unique<CpuComplianceBackend>());
  bp.set_factor(fp);
  bq.set_factor(fq);
  MatrixX Wp, WOp, Wq, WOq, Wp_cpu, WOp_cpu, Wq_cpu, WOq_cpu;
  std::vector<ComplianceJob> jobs{{&bp, &p.H, &p.H_O, &Wp, &WOp}, {&bq, &q.H, &q.H_O, &Wq, &WOq}};
  compute_compliance(jobs);
  EXPECT_TRUE(bp.fell_back());
  EXPECT_TRUE(bq.fell_back());
  EXPECT_NE(bq.failure().find("injected fence timeout"), std::string::npos) << bq.failure();
  CpuComplianceBackend(fp).compute(p.H, p.H_O, Wp_cpu, WOp_cpu);
  CpuComplianceBackend(fq).compute(q.H, q.H_O, Wq_cpu, WOq_cpu);
  EXPECT_TRUE(same_bits(Wp, Wp_cpu) && same_bits(WOp, WOp_cpu));
  EXPECT_TRUE(same_bits(Wq, Wq_cpu) && same_bits(WOq, WOq_cpu));
}

TEST_F(VulkanBackendTest, InjectedFenceTimeoutThrowsAndTheNextStepRecovers) {
  SEEDED_RNG(rng);
  const auto [A, n, H, H_O] = random_problem(4, 4, 3, 10, 2, rng);
  m_backend->set_factor(eigen_factor(A, amd_permutation(A), true));
  MatrixX W, W_O, W_ref, W_O_ref;
  m_backend->inject_fault_for_test(InjectedFault::fence_timeout);
  try {
    m_backend->compute(H, H_O, W, W_O);
    ADD_FAILURE() << "expected VulkanError(VK_TIMEOUT)";
  } catch (const VulkanError& e) {
    EXPECT_TRUE(e.timed_out()) << e.what();
    EXPECT_EQ(e.call(), "vkWaitForFences");
  }
  m_backend->compute(H, H_O, W, W_O);
  reference(A, H, H_O, W_ref, W_O_ref);
  EXPECT_LE(relative_difference(W, W_ref), 1e-10);
}

/// A task of the one-dispatch solve that can never go on polls its share, gives up and counts
/// itself: compute() then solves again one dispatch per level and returns the right W all the same.
TEST_F(VulkanBackendTest, DataflowWaitThatRunsOutSolvesAgainByLevels) {
  SEEDED_RNG(rng);
  const auto [A, n, H, H_O] = random_problem(5, 4, 4, 12, 3, rng);
  MatrixX W, W_O, W_ref, W_O_ref;
  reference(A, H, H_O, W_ref, W_O_ref);
  VulkanBackendOptions o;
  o.solve_schedule = SolveSchedule::dataflow;
  VulkanComplianceBackend gpu(m_context, o);
  gpu.set_factor(eigen_factor(A, amd_permutation(A), true));
  gpu.compute(H, H_O, W, W_O);
  const std::size_t before = gpu.stats().dataflow_fallbacks;
  gpu.inject_fault_for_test(InjectedFault::solve_wait);
  gpu.compute(H, H_O, W, W_O);
  EXPECT_EQ(gpu.stats().dataflow_fallbacks, before + 1) << "the stuck task gave up and the solve ran again";
  EXPECT_LE(relative_difference(W, W_ref), 1e-10);
  EXPECT_LE(relative_difference(W_O, W_O_ref), 1e-10);
  VectorX dx;
  gpu.device_correction(VectorX::Ones(H.rows()), dx);  // X is whole
  const VectorX expected = Eigen::SimplicialLDLT<SparseMatrix>(A).solve(VectorX(H.transpose() * VectorX::Ones(H.rows())));
  EXPECT_LE((dx - expected).cwiseAbs().maxCoeff() / expected.cwiseAbs().maxCoeff(), 1e-10);
  gpu.compute(H, H_O, W, W_O);  // the hook was for one compute()
  EXPECT_LE(gpu.stats().dataflow_fallbacks, before + 2);
  EXPECT_LE(relative_difference(W, W_ref), 1e-10);
}

TEST_F(VulkanBackendTest, ZeroDeadlineTimesOutOrCompletesButNeverReturnsStaleData) {
  SEEDED_RNG(rng);
  const auto [A, n, H, H_O] = random_problem(6, 6, 5, 40, 4, rng);
  m_backend->set_factor(eigen_factor(A, amd_permutation(A), true));
  MatrixX W, W_O, W_ref, W_O_ref;
  reference(A, H, H_O, W_ref, W_O_ref);
  m_context->set_fence_timeout(std::chrono::nanoseconds(0));  // a real vkWaitForFences deadline
  bool completed = false;
  try {
    m_backend->compute(H, H_O, W, W_O);
    completed = true;
  } catch (const VulkanError& e) {
    EXPECT_TRUE(e.timed_out()) << e.what();
  }
  if (completed) { EXPECT_LE(relative_difference(W, W_ref), 1e-10); }
  m_context->set_fence_timeout(std::chrono::seconds(5));
  m_backend->compute(H, H_O, W, W_O);  // waits for the abandoned submission first
  EXPECT_LE(relative_difference(W, W_ref), 1e-10);
  EXPECT_LE(relative_difference(W_O, W_O_ref), 1e-10);
}

TEST_F(VulkanBackendTest, InjectedDeviceLossIsReportedAndSticky) {
  SEEDED_RNG(rng);
  const SparseMatrix A = random_spd(3, 3, 3, rng);
  const int n = static_cast<int>(A.rows());
  const SparseMatrix H = random_constraints(4, n, rng);
  m_backend->set_factor(eigen_factor(A, amd_permutation(A), true));
  MatrixX W, W_O;
  m_backend->inject_fault_for_test(InjectedFault::device_lost);
  try {
    m_backend->compute(H, SparseMatrix(0, n), W, W_O);
    ADD_FAILURE() << "expected VulkanError(VK_ERROR_DEVICE_LOST)";
  } catch (const VulkanError& e) {
    EXPECT_TRUE(e.device_lost()) << e.what();
  }
  try {
    m_backend->compute(H, SparseMatrix(0, n), W, W_O);
    ADD_FAILURE() << "a lost backend must keep failing";
  } catch (const VulkanError& e) {
    EXPECT_TRUE(e.device_lost()) << e.what();
  }
}

/// CHOLMOD's factors (simplicial LDLᵀ and supernodal LLᵀ, explicit supernode zeros included)
/// against CHOLMOD's own solve: the factor_view() → GPU path end to end.
class VulkanBackendCholmod : public VulkanBackendTest, public ::testing::WithParamInterface<host::FactorKind> {};

TEST_P(VulkanBackendCholmod, MatchesCholmodSolve) {
  SEEDED_RNG(rng);
  const auto [A, n, H, H_O] = random_problem(8, 8, 8, 60, 10, rng);  // 1536 DOFs
  host::CholmodFactorization chol({.kind = GetParam()});
  chol.factorize(A);
  m_backend->set_factor(chol.factor_view());
  MatrixX W, W_O;
  m_backend->compute(H, H_O, W, W_O);
  const MatrixX Y = chol.solve(MatrixX(H.transpose()));
  const MatrixX W_ref = H * Y;
  const MatrixX W_O_ref = H_O * Y;
  EXPECT_LE(relative_difference(W, W_ref), 1e-10);
  EXPECT_LE(relative_difference(W_O, W_O_ref), 1e-10);

  // The CPU reference backend (the oracle of docs/design.md §5.2) on the same factor.
  CpuComplianceBackend cpu;
  cpu.set_factor(chol.factor_view());
  MatrixX W_cpu, W_O_cpu;
  cpu.compute(H, H_O, W_cpu, W_O_cpu);
  EXPECT_LE(relative_difference(W, W_cpu), 1e-10);
  EXPECT_LE(relative_difference(W_O, W_O_cpu), 1e-10);
}

INSTANTIATE_TEST_SUITE_P(Kinds, VulkanBackendCholmod,
                         ::testing::Values(host::FactorKind::simplicial_ldlt, host::FactorKind::supernodal_llt),
                         [](const auto& info) {
                           return info.param == host::FactorKind::simplicial_ldlt ? std::string("simplicial_ldlt")
                                                                                  : std::string("supernodal_llt");
                         });

/// A dense 380 × 380 system is one supernode. Asked for 1024-wide panels, the backend cuts it at
/// 256 columns: a panel of 362 or more columns made Mesa's llvmpipe stop the partitioned
/// inverse's loops early without an error (a wrong Q, W off by 1e-3 relative). The panels' rows
/// in task blocks of 256, 32 and 5 rows give the same W. Every chunk has ⌈124/R⌉ diagonal tasks of
/// the second panel; one whose columns reach the first panel (a row with a DOF below 256) also
/// ⌈256/R⌉ diagonal tasks of the first and ⌈124/R⌉ update tasks into the second.
TEST_F(VulkanBackendTest, WidePanelsAreCutAt256AndTheirRowsIntoTasks) {
  SEEDED_RNG(rng);
  const int n = 380;
  const SparseMatrix A = dense_spd(n, rng);
  const SparseMatrix H = random_constraints(20, n, rng);
  const SparseMatrix H_O = random_selector(4, n, rng);
  MatrixX W_ref, W_O_ref;
  reference(A, H, H_O, W_ref, W_O_ref);
  const std::vector<int> identity = natural_order(n);
  for (const std::uint32_t rows : {256u, 32u, 5u}) {
    VulkanBackendOptions o;
    o.solve_workgroup_size = 1024;
    o.solve_task_rows = rows;
    VulkanComplianceBackend gpu(m_context, o);
    EXPECT_EQ(gpu.stats().task_rows, rows);
    for (const bool ldlt : {false, true}) {
      expect_reference(gpu, eigen_factor(A, identity, ldlt), H, H_O, W_ref, W_O_ref,
                       std::to_string(rows) + " rows, " + (ldlt ? "LDLt" : "LLt"));
      EXPECT_EQ(gpu.stats().panels, 2u) << "380 columns = 256 + 124";
      // The chunks in the tree column order: the rows of H, then those of H_O, each sorted by
      // their lowest column (the identity ordering: their lowest DOF).
      std::vector<int> lowest;
      for (const SparseMatrix* block : {&H, &H_O}) {
        std::vector<int> part(static_cast<std::size_t>(block->rows()), n);
        for (Index c = 0; c < block->outerSize(); ++c)
          for (SparseMatrix::InnerIterator it(*block, c); it; ++it)
            part[static_cast<std::size_t>(it.row())] = std::min(part[static_cast<std::size_t>(it.row())], static_cast<int>(c));
        std::stable_sort(part.begin(), part.end());
        lowest.insert(lowest.end(), part.begin(), part.end());
      }
      const std::size_t w = gpu.stats().task_columns, blocks_256 = (256 + rows - 1) / rows, blocks_124 = (124 + rows - 1) / rows;
      std::size_t expected = 0;
      for (std::size_t c0 = 0; c0 < lowest.size(); c0 += w) {
        const bool reaches_first = *std::min_element(lowest.begin() + c0, lowest.begin() + std::min(c0 + w, lowest.size())) < 256;
        expected += blocks_124 + (reaches_first ? blocks_256 + blocks_124 : 0);
      }
      EXPECT_EQ(gpu.stats().schedule.tasks, expected) << rows << " rows";
      EXPECT_EQ(gpu.stats().schedule.critical_path, 256u + 124u) << "cutting rows does not shorten a row's chain";
    }
  }
}

}  // namespace
}  // namespace isoneedle::gpu
