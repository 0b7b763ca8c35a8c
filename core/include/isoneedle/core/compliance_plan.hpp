#pragma once
/// The compliance plan: what the compliance backends derive from patterns alone — of the factor
/// (FactorPlan, once per factor pattern) and of the rows (RowPlan, once per pattern of [H; H_O]) —
/// built in one place, so that the CPU reference and the Vulkan backend take one elimination-tree
/// reach walk (docs/design.md §5.1, docs/gpu.md "The algorithm" and "The level schedule").
#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "isoneedle/core/sparse_factor.hpp"
#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// A panel of L: columns first..first+size-1, a slice of a supernode (every column but the last
/// has the next as its parent and the same rows below).
struct FactorPanel {
  std::uint32_t first = 0, size = 0;
};
/// Rows a..b-1 of a panel's column (local rows, a ≥ its size: below the panel) that fall into one
/// ancestor panel, `target`: the rows one update of the solve writes.
struct PanelUpdate {
  std::uint32_t target = 0;
  std::uint32_t a = 0, b = 0;
};

/// What the pattern of a factor A = Pᵀ L D Lᵀ P gives, independent of the rows: P and P⁻¹, the
/// elimination tree, the panels (supernodes of at most `panel_width` columns; Ng & Peyton 1993,
/// Davis 2006 §4.8), the panel tree, each panel's updates of its ancestors, the runs of the
/// partitioned inverse and the levels of the backward solve.
struct FactorPlan {
  FactorPlan() = default;
  /// Validates the pattern (validate_factor_pattern(): InputError naming what is wrong) and builds
  /// the plan. `panel_width` ≥ 1 and `backward_columns` ≥ 1 (ContractViolation otherwise; 0: the
  /// panel width, one block per panel).
  FactorPlan(const SparseFactor& factor, std::uint32_t panel_width, std::uint32_t backward_columns = 0);

  /// True if `factor` has this plan's pattern: n, perm, col_ptr, row_index (parent follows).
  bool has_pattern_of(const SparseFactor& factor) const;

  int n = 0;
  std::uint32_t panel_width = 0;
  std::vector<int> perm, inverse_perm;  ///< P (as SparseFactor::perm) and P⁻¹: inverse_perm[perm[k]] = k
  std::vector<int> parent;              ///< the elimination tree
  std::vector<int> col_ptr, row_index;  ///< the pattern of L
  std::vector<FactorPanel> panels;      ///< in column order
  std::vector<std::uint32_t> panel_of;  ///< per column of L: its panel
  std::vector<std::int32_t> panel_parent;  ///< per panel: the panel of its last column's parent, or −1
  std::vector<std::uint32_t> update_ptr;   ///< per panel: its updates, updates[update_ptr[p] .. update_ptr[p+1])
  std::vector<PanelUpdate> updates;
  /// The partitioned inverse's table: (first, size, row_begin, row_end) per run of at most
  /// panel_width rows of a panel (shaders/compliance_partitioned_inverse.comp).
  std::vector<std::uint32_t> inverse_runs;
  /// The backward solve: (first, size, c0, c1) per block of at most `backward_columns` columns
  /// c0..c1-1 of a panel, by the panel's height from the root down; level h is blocks
  /// backward_level_begin[h] .. backward_level_begin[h+1] (shaders/compliance_backward_solve.comp).
  std::vector<std::uint32_t> backward_blocks, backward_level_begin;
};

/// Which rows of [H; H_O] share a column chunk of the solve (docs/gpu.md "The level schedule", step 0).
enum class SolveColumnOrder {
  tree,   ///< the rows of H, then those of H_O, each stably sorted by their lowest factor column:
          ///< rows in one subtree of the elimination tree share a chunk, so fewer chunks read a panel
  given,  ///< the rows in their given order
};

struct RowPlanOptions {
  SolveColumnOrder column_order = SolveColumnOrder::tree;
  std::uint32_t task_columns = 1;  ///< columns per solve task (≥ 1): a chunk
  std::uint32_t task_rows = 1;     ///< rows per solve task (≥ 1)
  /// The device solve's schedule: active panels, levels, tasks, pairs and their waits.
  bool schedule = true;
  /// Each column's reach also in the order of the column-oriented forward substitution of the CPU
  /// reference (elimination_order()).
  bool elimination_order = false;
};

/// One level of the solve, counted from its schedule.
struct SolveLevel {
  std::size_t tasks = 0;    ///< workgroups of the level
  std::uint64_t chain = 0;  ///< the longest task's chain of Q entries (RowPlanStats::critical_path's term)
  std::size_t pairs = 0;    ///< that task's pairs, each a round trip through shared memory and y
};

/// What a row plan holds and what its schedule costs, as one value (RowPlan::stats()).
struct RowPlanStats {
  std::size_t columns = 0;         ///< m + k
  std::size_t reach_nonzeros = 0;  ///< Σ |reach| over the columns: the entries of X and X_O
  std::size_t active_panels = 0;   ///< panels holding a node of some column's reach
  std::size_t active_rows = 0;     ///< their rows
  std::size_t levels = 0;          ///< levels of the tree of the active panels (one dispatch each)
  std::size_t tasks = 0;           ///< solve tasks (workgroups) over all levels
  std::size_t pairs = 0;           ///< solve pairs over all tasks
  /// Bytes the solve's levels move: per pair its rows of Q, its 32-byte descriptor, the source's
  /// y, its rows' indices and y or x (no cache reuse counted; the scatter and the Gram pass not
  /// included).
  std::uint64_t bytes = 0;
  /// The sum over the levels of the longest task's chain: the entries of Q that its longest row
  /// sums pair after pair.
  std::uint64_t critical_path = 0;
  /// The same chain for the one-dispatch solve: a pair starts once its source panel's updates
  /// have finished, an update task once the updates of its rows from the levels below have.
  std::uint64_t dataflow_critical_path = 0;
  std::vector<SolveLevel> levels_detail;  ///< per level, from the leaves up
};

/// What the pattern of the rows [H; H_O] gives on a FactorPlan: each row's column of the solve, the
/// columns of P [Hᵀ H_Oᵀ], the elimination-tree reach of every column (Gilbert 1994; Davis 2006
/// §4.1: the union of the tree paths from its nonzeros to the root; ascending, and, on request, in
/// the forward substitution's order), and the device solve's schedule (docs/gpu.md "The level
/// schedule"). Rebuilt with build() when the rows' pattern changes; the storage is kept, so a
/// rebuild with sizes seen before allocates nothing.
class RowPlan {
public:
  /// `H` (m by n) and `H_O` (k by n, or 0 by anything when k = 0), compressed; n = factor.n.
  /// The factor plan must outlive this plan's use (its arrays are read, not copied).
  void build(const FactorPlan& factor, const SparseMatrix& H, const SparseMatrix& H_O, const RowPlanOptions& options);
  /// True after build() with the pattern of these `H` and `H_O` (compressed) and the same options.
  bool built_for(const SparseMatrix& H, const SparseMatrix& H_O, const RowPlanOptions& options) const;
  /// Forgets the rows' pattern (the next built_for() is false): the factor plan has changed.
  void invalidate() { m_valid = false; }
  /// Counted from the arrays on request (not paid per build).
  RowPlanStats stats() const;

  Index m = 0, k = 0;
  std::uint32_t chunks = 0;     ///< column chunks of task_columns columns
  std::uint32_t key_count = 0;  ///< 1 + panels × chunks: the one-dispatch solve's counters
  std::uint32_t active_panels = 0;
  /// Row of [H; H_O] → its column of the solve (the rows of H keep the first m columns).
  std::vector<std::uint32_t> column_of_row;
  /// The columns of P [Hᵀ H_Oᵀ] (CSC: h_ptr, h_index the permuted rows) and, per nonzero of H and
  /// then of H_O (in their storage order), its position in h_index.
  std::vector<std::uint32_t> h_ptr, h_index, value_slot;
  /// Per column its reach, ascending (CSC).
  std::vector<std::uint32_t> reach_ptr, reach;
  /// With RowPlanOptions::elimination_order: per column its reach in the order of Davis's ereach
  /// (the new part of each start's tree path, the later starts' first), the forward substitution's.
  std::vector<std::uint32_t> order_ptr, order;
  /// The rows of the active panels, ascending.
  std::vector<std::uint32_t> active_rows;
  /// The solve's schedule: level h is tasks level_begin[h] .. level_begin[h+1]; per task
  /// (pair_begin, pair_end, c0, c1) and its sync (wait key, wait value, raised key, 0); per pair
  /// k_pair_words words (shaders/compliance_forward_solve.comp).
  std::vector<std::uint32_t> level_begin, tasks, sync, pairs;
  static constexpr std::uint32_t k_pair_words = 8;

private:
  void order_columns(const FactorPlan& f, const SparseMatrix& H, const SparseMatrix& H_O, SolveColumnOrder order);
  void walk_reaches(const FactorPlan& f, bool elimination_order, bool schedule);
  /// The active panels' heights, the chunks reaching each and the panels by height; returns the levels.
  std::uint32_t sort_active_panels(const FactorPlan& f);
  void build_schedule(const FactorPlan& f);
  std::uint32_t key_of(std::uint32_t panel, std::uint32_t chunk) const { return 1 + panel * chunks + chunk; }

  bool m_valid = false;
  RowPlanOptions m_options;
  std::vector<int> m_h_outer, m_h_inner, m_ho_outer, m_ho_inner;
  // Scratch kept across builds: per panel the last column whose reach holds it, that reach's first
  // row in it and the panel's height (−1: not active); a column's reached panels and the nodes and
  // segments of its walk; per (panel, chunk) whether the chunk reaches the panel; the tree column
  // order; counting sorts' cursors; per counter key the update tasks counted so far.
  std::vector<std::int32_t> m_panel_mark, m_height;
  std::vector<std::uint32_t> m_panel_entry, m_reached, m_walk, m_segments, m_landed;
  std::vector<std::uint8_t> m_touched;
  std::vector<std::uint32_t> m_touch_ptr, m_touch_chunks, m_lowest, m_row_at, m_next, m_height_ptr, m_active_by_height;
  struct Hit {  // a source panel's update of a target panel, in one level
    std::uint32_t target, source, update;
    std::uint32_t next = 0;  // the first of its rows not yet in a block
  };
  struct Range {  // the rows a..b-1 of a source that fall into one block of the target
    std::uint32_t source, a, b;
  };
  std::vector<Hit> m_hits;
  std::vector<Range> m_in_block;
  std::uint32_t m_columns = 0;
};

/// The reach of the sparse right-hand side with nonzeros at the permuted rows `start` (of P A Pᵀ):
/// the rows of x = L⁻¹ b that can be nonzero, in the forward substitution's order (as
/// RowPlan::order). The walk of RowPlan::build() on one column.
std::vector<int> elimination_reach(const FactorPlan& factor, std::span<const int> start);

}  // namespace isoneedle
