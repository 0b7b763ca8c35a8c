// The compliance plan (core/compliance_plan.hpp) against the code it replaced, case by case on
// factors of random sparse matrices and of tetrahedral box meshes (the liver-like patterns of the
// other tests) under several orderings: the reach of every column against a plain node-by-node
// elimination-tree walk, the forward substitution's order against Davis's ereach as the CPU
// backend walked it, the panels against the supernode rule, and the device solve's schedule
// (column order, columns of P Hᵀ, reach, active rows, levels, tasks, pairs, waits) against the
// Vulkan backend's earlier pattern analysis, kept here verbatim as the reference.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <numeric>
#include <random>
#include <set>
#include <string>
#include <span>
#include <utility>
#include <vector>

#include "isoneedle/core/box_mesh.hpp"
#include "isoneedle/core/compliance_plan.hpp"
#include "isoneedle/core/error.hpp"
#include "support/reference_compliance_plan.hpp"
#include "support/seeded.hpp"

namespace isoneedle {
namespace {

/// The pattern of L for the symmetric pattern `adjacency` (lists of neighbours, no diagonal) taken
/// in the order `perm` (row k of P A Pᵀ is node perm[k]): a symbolic Cholesky factorization
/// (column j: its rows in A below j and its children's rows below j). Values 1, D = 1.
SparseFactor symbolic_factor(const std::vector<std::vector<int>>& adjacency, const std::vector<int>& perm) {
  const int n = static_cast<int>(adjacency.size());
  std::vector<int> inv(n);
  for (int k = 0; k < n; ++k) inv[perm[k]] = k;
  std::vector<std::set<int>> cols(n);
  for (int v = 0; v < n; ++v)
    for (int w : adjacency[v])
      if (inv[w] > inv[v]) cols[inv[v]].insert(inv[w]);
  SparseFactor f;
  f.n = n;
  f.perm = perm;
  f.parent.assign(n, -1);
  f.col_ptr.assign(1, 0);
  for (int j = 0; j < n; ++j) {
    if (!cols[j].empty()) {
      const int p = *cols[j].begin();
      f.parent[j] = p;
      for (int r : cols[j])
        if (r > p) cols[p].insert(r);
    }
    f.row_index.push_back(j);
    for (int r : cols[j]) f.row_index.push_back(r);
    f.col_ptr.push_back(static_cast<int>(f.row_index.size()));
  }
  f.values.assign(f.row_index.size(), 1.0);
  f.diagonal.assign(n, 1.0);
  return f;
}

std::vector<std::vector<int>> random_adjacency(int n, double degree, std::mt19937& rng) {
  std::vector<std::set<int>> adj(n);
  std::uniform_int_distribution<int> node(0, n - 1);
  for (int e = 0; e < static_cast<int>(degree * n / 2); ++e) {
    const int a = node(rng), b = node(rng);
    if (a == b) continue;
    adj[a].insert(b);
    adj[b].insert(a);
  }
  std::vector<std::vector<int>> out;
  for (const auto& s : adj) out.emplace_back(s.begin(), s.end());
  return out;
}

/// The DOF adjacency of a tetrahedral box mesh (3 DOFs per node, coupled within each element).
std::vector<std::vector<int>> mesh_adjacency(int nx, int ny, int nz) {
  const Mesh mesh = box_tetrahedra(Vec3(0, 0, 0), Vec3(1, 1, 1), nx, ny, nz);
  const int n = 3 * static_cast<int>(mesh.vertices.rows());
  std::vector<std::set<int>> adj(n);
  for (Index t = 0; t < mesh.tetrahedra.rows(); ++t)
    for (int a = 0; a < 4; ++a)
      for (int b = 0; b < 4; ++b)
        for (int da = 0; da < 3; ++da)
          for (int db = 0; db < 3; ++db) {
            const int u = 3 * static_cast<int>(mesh.tetrahedra(t, a)) + da, v = 3 * static_cast<int>(mesh.tetrahedra(t, b)) + db;
            if (u != v) adj[u].insert(v);
          }
  std::vector<std::vector<int>> out;
  for (const auto& s : adj) out.emplace_back(s.begin(), s.end());
  return out;
}

/// Reverse Cuthill–McKee from node 0: a bandwidth-reducing order whose factor has wide supernodes.
std::vector<int> reverse_cuthill_mckee(const std::vector<std::vector<int>>& adj) {
  const int n = static_cast<int>(adj.size());
  std::vector<int> order;
  std::vector<char> seen(n, 0);
  for (int root = 0; root < n; ++root) {
    if (seen[root]) continue;
    seen[root] = 1;
    order.push_back(root);
    for (std::size_t q = order.size() - 1; q < order.size(); ++q)
      for (int w : adj[order[q]])
        if (!seen[w]) {
          seen[w] = 1;
          order.push_back(w);
        }
  }
  std::reverse(order.begin(), order.end());
  return order;
}

SparseMatrix random_rows(int rows, int n, int per_row, std::mt19937& rng) {
  std::uniform_int_distribution<int> dof(0, n - 1);
  std::uniform_real_distribution<double> u(0.1, 1.0);
  Triplets t;
  for (int r = 0; r < rows; ++r)
    for (int e = 0; e < per_row; ++e) t.emplace_back(r, dof(rng), u(rng));
  SparseMatrix H(rows, n);
  H.setFromTriplets(t.begin(), t.end());
  H.makeCompressed();
  return H;
}

/// The supernode rule, set by set: column j+1 continues j's panel if parent(j) = j+1, the rows of
/// j below j are those of j+1 with j+1, and the panel has fewer than `width` columns.
std::vector<FactorPanel> reference_panels(const SparseFactor& f, std::uint32_t width) {
  std::vector<FactorPanel> out;
  auto rows = [&](int j) { return std::vector<int>(f.row_index.begin() + f.col_ptr[j], f.row_index.begin() + f.col_ptr[j + 1]); };
  for (int j = 0; j < f.n; ++j) {
    bool join = !out.empty() && f.parent[j - 1] == j && out.back().size < width;
    if (join) {
      std::vector<int> below = rows(j - 1);
      below.erase(below.begin());
      join = below == rows(j);
    }
    if (join)
      ++out.back().size;
    else
      out.push_back({static_cast<std::uint32_t>(j), 1});
  }
  return out;
}

struct PlanCase {
  const char* name;
  SparseFactor factor;
};

std::vector<PlanCase> plan_cases(std::mt19937& rng) {
  std::vector<PlanCase> out;
  auto identity = [](int n) {
    std::vector<int> p(n);
    std::iota(p.begin(), p.end(), 0);
    return p;
  };
  for (const double degree : {2.0, 4.0, 8.0}) {
    const auto adj = random_adjacency(150, degree, rng);
    std::vector<int> shuffled = identity(150);
    std::shuffle(shuffled.begin(), shuffled.end(), rng);
    out.push_back({"random sparse, natural order", symbolic_factor(adj, identity(150))});
    out.push_back({"random sparse, random order", symbolic_factor(adj, shuffled)});
    out.push_back({"random sparse, reverse Cuthill-McKee", symbolic_factor(adj, reverse_cuthill_mckee(adj))});
  }
  const auto mesh = mesh_adjacency(4, 3, 5);
  out.push_back({"tetrahedral box mesh, natural order", symbolic_factor(mesh, identity(static_cast<int>(mesh.size())))});
  out.push_back({"tetrahedral box mesh, reverse Cuthill-McKee", symbolic_factor(mesh, reverse_cuthill_mckee(mesh))});
  return out;
}

TEST(CompliancePlan, FactorPlanPanelsFollowTheSupernodeRuleAndTheTree) {
  SEEDED_RNG(rng);
  for (const PlanCase& c : plan_cases(rng))
    for (const std::uint32_t width : {1u, 4u, 32u, 128u}) {
      SCOPED_TRACE(std::string(c.name) + ", panel width " + std::to_string(width));
      const FactorPlan plan(c.factor, width);
      const std::vector<FactorPanel> expected = reference_panels(c.factor, width);
      ASSERT_EQ(plan.panels.size(), expected.size());
      for (std::size_t p = 0; p < expected.size(); ++p) {
        EXPECT_EQ(plan.panels[p].first, expected[p].first);
        EXPECT_EQ(plan.panels[p].size, expected[p].size);
        const int last = static_cast<int>(expected[p].first + expected[p].size) - 1;
        EXPECT_EQ(plan.panel_parent[p], c.factor.parent[last] < 0 ? -1 : static_cast<std::int32_t>(plan.panel_of[c.factor.parent[last]]));
        for (std::uint32_t t = 0; t < expected[p].size; ++t) EXPECT_EQ(plan.panel_of[expected[p].first + t], p);
        // The updates cover the panel's below rows, one target panel each, in order.
        std::uint32_t covered = expected[p].size;
        for (std::uint32_t u = plan.update_ptr[p]; u < plan.update_ptr[p + 1]; ++u) {
          const PanelUpdate& up = plan.updates[u];
          EXPECT_EQ(up.a, covered);
          for (std::uint32_t r = up.a; r < up.b; ++r)
            EXPECT_EQ(plan.panel_of[c.factor.row_index[c.factor.col_ptr[expected[p].first] + r]], up.target);
          covered = up.b;
        }
        EXPECT_EQ(covered, static_cast<std::uint32_t>(c.factor.col_ptr[expected[p].first + 1] - c.factor.col_ptr[expected[p].first]));
      }
      EXPECT_TRUE(plan.has_pattern_of(c.factor));
    }
}

// The correction's backward solve: every column of every panel in exactly one block of at most
// the block width, and a panel's blocks in a later level than its parent panel's (from the root).
TEST(CompliancePlan, BackwardBlocksCoverEveryColumnOnceAfterTheirAncestors) {
  SEEDED_RNG(rng);
  for (const PlanCase& c : plan_cases(rng))
    for (const auto& [width, columns] : {std::pair{1u, 0u}, {32u, 8u}, {128u, 8u}, {128u, 3u}, {4u, 16u}}) {
      SCOPED_TRACE(std::string(c.name) + ", panel width " + std::to_string(width) + ", block " + std::to_string(columns));
      const FactorPlan plan(c.factor, width, columns);
      const std::uint32_t block_width = columns == 0 ? width : columns;
      std::vector<int> seen(static_cast<std::size_t>(c.factor.n), 0);
      std::vector<int> level_of_panel(plan.panels.size(), -1);
      ASSERT_EQ(plan.backward_level_begin.front(), 0u);
      ASSERT_EQ(plan.backward_level_begin.back() * 4, plan.backward_blocks.size());
      for (std::size_t h = 0; h + 1 < plan.backward_level_begin.size(); ++h)
        for (std::uint32_t k = plan.backward_level_begin[h]; k < plan.backward_level_begin[h + 1]; ++k) {
          const std::uint32_t f = plan.backward_blocks[4 * k], s = plan.backward_blocks[4 * k + 1];
          const std::uint32_t c0 = plan.backward_blocks[4 * k + 2], c1 = plan.backward_blocks[4 * k + 3];
          const std::uint32_t p = plan.panel_of[f];
          ASSERT_EQ(plan.panels[p].first, f);
          ASSERT_EQ(plan.panels[p].size, s);
          ASSERT_LT(c0, c1);
          ASSERT_LE(c1, s);
          EXPECT_LE(c1 - c0, block_width);
          for (std::uint32_t t = c0; t < c1; ++t) ++seen[f + t];
          EXPECT_TRUE(level_of_panel[p] < 0 || level_of_panel[p] == static_cast<int>(h)) << "a panel's blocks share a level";
          level_of_panel[p] = static_cast<int>(h);
        }
      for (int j = 0; j < c.factor.n; ++j) EXPECT_EQ(seen[j], 1) << "column " << j;
      for (std::size_t p = 0; p < plan.panels.size(); ++p) {
        if (plan.panel_parent[p] < 0) continue;
        EXPECT_GT(level_of_panel[p], level_of_panel[plan.panel_parent[p]]) << "panel " << p << " after its parent";
      }
    }
}

TEST(CompliancePlan, ReachAndEliminationOrderEqualTheNodeByNodeWalks) {
  SEEDED_RNG(rng);
  for (const PlanCase& c : plan_cases(rng)) {
    SCOPED_TRACE(c.name);
    const FactorPlan plan(c.factor, 32);
    const SparseMatrix H = random_rows(17, c.factor.n, 6, rng), H_O = random_rows(5, c.factor.n, 1, rng);
    for (const SolveColumnOrder order : {SolveColumnOrder::tree, SolveColumnOrder::given}) {
      RowPlan rows;
      rows.build(plan, H, H_O, {.column_order = order, .task_columns = 2, .task_rows = 8, .schedule = false, .elimination_order = true});
      EXPECT_TRUE(rows.built_for(H, H_O, {.column_order = order, .task_columns = 2, .task_rows = 8, .schedule = false, .elimination_order = true}));
      EXPECT_FALSE(rows.built_for(H, H_O, {.column_order = order, .task_columns = 3, .task_rows = 8, .schedule = false, .elimination_order = true}));
      std::size_t total = 0;
      for (std::size_t col = 0; col + 1 < rows.h_ptr.size(); ++col) {
        const std::span<const std::uint32_t> start(rows.h_index.data() + rows.h_ptr[col], rows.h_ptr[col + 1] - rows.h_ptr[col]);
        const std::vector<std::uint32_t> reach(rows.reach.begin() + rows.reach_ptr[col], rows.reach.begin() + rows.reach_ptr[col + 1]);
        const std::vector<std::uint32_t> elim(rows.order.begin() + rows.order_ptr[col], rows.order.begin() + rows.order_ptr[col + 1]);
        EXPECT_EQ(reach, test::plain_reach(c.factor, start)) << "column " << col;
        EXPECT_EQ(elim, test::ereach(c.factor, start)) << "column " << col;
        total += reach.size();
      }
      EXPECT_EQ(rows.stats().reach_nonzeros, total);
    }
    // One right-hand side, starts in any order and repeated.
    std::uniform_int_distribution<int> row(0, c.factor.n - 1);
    for (int trial = 0; trial < 20; ++trial) {
      const std::vector<int> start{row(rng), row(rng), row(rng), row(rng)};
      std::vector<std::uint32_t> s(start.begin(), start.end());
      s.push_back(s.front());
      const std::vector<int> repeated(s.begin(), s.end());
      const std::vector<int> got = elimination_reach(plan, repeated);
      const std::vector<std::uint32_t> expected = test::ereach(c.factor, s);
      EXPECT_EQ(std::vector<std::uint32_t>(got.begin(), got.end()), expected);
    }
  }
}

TEST(CompliancePlan, TheSolveScheduleIsTheOneTheDeviceAnalysisBuilt) {
  SEEDED_RNG(rng);
  for (const PlanCase& c : plan_cases(rng))
    for (const std::uint32_t width : {8u, 32u, 128u})
      for (const RowPlanOptions options : {RowPlanOptions{.column_order = SolveColumnOrder::tree, .task_columns = 2, .task_rows = 32},
                                           RowPlanOptions{.column_order = SolveColumnOrder::given, .task_columns = 1, .task_rows = 4},
                                           RowPlanOptions{.column_order = SolveColumnOrder::tree, .task_columns = 5, .task_rows = 3}}) {
        SCOPED_TRACE(std::string(c.name) + ", panel width " + std::to_string(width) + ", " + std::to_string(options.task_columns) +
                     " columns, " + std::to_string(options.task_rows) + " rows per task");
        const FactorPlan plan(c.factor, width);
        RowPlan rows;
        for (const int m : {1, 13, 40}) {  // one plan rebuilt: its kept storage must not leak between builds
          const SparseMatrix H = random_rows(m, c.factor.n, 12, rng), H_O = random_rows(m % 7, c.factor.n, 1, rng);
          rows.build(plan, H, H_O, options);
          test::expect_schedule_of_reference(plan, rows, H, H_O, options);
        }
      }
}

TEST(CompliancePlan, RejectsAFactorThatIsNotAnEliminationTreeFactor) {
  SEEDED_RNG(rng);
  SparseFactor f = plan_cases(rng).front().factor;
  f.parent[0] = f.parent[0] == -1 ? 1 : -1;  // not column 0's first row below the diagonal
  EXPECT_THROW(FactorPlan(f, 32), InputError);
}

}  // namespace
}  // namespace isoneedle
