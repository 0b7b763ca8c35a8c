// The compliance plan: see compliance_plan.hpp, docs/design.md §5.1 and docs/gpu.md "The algorithm".
#include "isoneedle/core/compliance_plan.hpp"

#include <algorithm>
#include <numeric>

#include "isoneedle/core/assert.hpp"

namespace isoneedle {
namespace {

/// Where the walk of one column keeps its marks and what it found.
struct Walk {
  std::vector<std::int32_t>& mark;     // per panel: the last column whose reach holds it
  std::vector<std::uint32_t>& entry;   // per panel: that reach's first local row in it
  std::vector<std::uint32_t>& reached;  // the column's panels, in the order reached
  std::vector<std::uint32_t>* walk;     // with the elimination order: the new nodes, start by start
  std::vector<std::uint32_t>* segments;  // (begin, end) in *walk per start
};

/// The elimination-tree reach of one column (the one walk of the plan), panel by panel: inside a
/// panel parent(j) = j + 1, so a path that enters a panel at node j covers j up to the panel's
/// last node and leaves it from there, wherever it entered. A panel already on the column's reach
/// only has its entry lowered, and the walk stops there. The reach is then the reached panels in
/// ascending order, each from its entry to its end. The nodes a start adds are, node by node, what
/// Davis's ereach (2006 §4.3) climbs from it before it meets the reach so far: from the start to
/// the end of each newly reached panel, and into a reached one up to its old entry.
void walk_column(const FactorPlan& f, const std::uint32_t* start, std::size_t count, std::int32_t column, Walk& w) {
  for (std::size_t s = 0; s < count; ++s) {
    std::uint32_t node = start[s];
    const auto begin = static_cast<std::uint32_t>(w.walk ? w.walk->size() : 0);
    for (auto panel = static_cast<std::int32_t>(f.panel_of[node]);;) {
      const FactorPanel p = f.panels[static_cast<std::size_t>(panel)];
      const std::uint32_t entry = node - p.first;
      if (w.mark[panel] == column) {
        if (w.walk)
          for (std::uint32_t t = entry; t < w.entry[panel]; ++t) w.walk->push_back(p.first + t);
        w.entry[panel] = std::min(w.entry[panel], entry);
        break;
      }
      w.mark[panel] = column;
      w.entry[panel] = entry;
      w.reached.push_back(static_cast<std::uint32_t>(panel));
      if (w.walk)
        for (std::uint32_t t = entry; t < p.size; ++t) w.walk->push_back(p.first + t);
      const std::int32_t up = f.panel_parent[panel];
      if (up < 0) break;
      node = static_cast<std::uint32_t>(f.parent[p.first + p.size - 1]);
      panel = up;
    }
    if (w.segments) w.segments->insert(w.segments->end(), {begin, static_cast<std::uint32_t>(w.walk->size())});
  }
}

/// Davis's order from a walk: the starts' new nodes, the later starts' first (each climbing).
void append_elimination_order(const std::vector<std::uint32_t>& walk, const std::vector<std::uint32_t>& segments,
                              std::vector<std::uint32_t>& out) {
  for (std::size_t s = segments.size(); s > 0; s -= 2) out.insert(out.end(), walk.begin() + segments[s - 2], walk.begin() + segments[s - 1]);
}

}  // namespace

FactorPlan::FactorPlan(const SparseFactor& f, std::uint32_t width, std::uint32_t backward_columns)
    : n(f.n), panel_width(width) {
  ISONEEDLE_ASSERT(width >= 1, "FactorPlan: the panel width must be at least 1");
  if (backward_columns == 0) backward_columns = width;
  inverse_perm = validate_factor_pattern(f);
  perm = f.perm;
  parent = f.parent;
  col_ptr = f.col_ptr;
  row_index = f.row_index;
  // Panels (supernodes): column j+1 joins j's panel if parent(j) = j+1 and the pattern of column
  // j below its diagonal equals the pattern of column j+1 (Ng & Peyton 1993; Davis 2006 §4.8),
  // up to panel_width columns; the shaders rely on exactly this nesting.
  panel_of.assign(static_cast<std::size_t>(n), 0);
  for (int first = 0, j = 0; j < n; ++j) {
    bool join = j + 1 < n && static_cast<std::uint32_t>(j + 1 - first) < panel_width;
    if (join) {
      const int b = f.col_ptr[j], e = f.col_ptr[j + 1], b1 = f.col_ptr[j + 1], e1 = f.col_ptr[j + 2];
      join = e - b == e1 - b1 + 1 && e - b >= 2 && f.row_index[b + 1] == j + 1 &&
             std::equal(f.row_index.begin() + b + 1, f.row_index.begin() + e, f.row_index.begin() + b1);
    }
    if (!join) {
      for (int t = first; t <= j; ++t) panel_of[t] = static_cast<std::uint32_t>(panels.size());
      panels.push_back({static_cast<std::uint32_t>(first), static_cast<std::uint32_t>(j + 1 - first)});
      first = j + 1;
    }
  }
  // Per panel: its parent panel, the runs of its below rows that fall into one ancestor panel
  // (the solve's update pairs), and the runs of at most panel_width of its rows (the
  // partitioned-inverse table: (first, size, row_begin, row_end)).
  panel_parent.assign(panels.size(), -1);
  update_ptr.assign(panels.size() + 1, 0);
  for (std::size_t k = 0; k < panels.size(); ++k) {
    const auto [first, size] = panels[k];
    const int last = static_cast<int>(first + size) - 1;
    if (f.parent[last] >= 0) panel_parent[k] = static_cast<std::int32_t>(panel_of[f.parent[last]]);
    const auto rows = static_cast<std::uint32_t>(f.col_ptr[first + 1] - f.col_ptr[first]);  // size + |B|
    for (std::uint32_t r = size; r < rows;) {
      const std::uint32_t target = panel_of[f.row_index[f.col_ptr[first] + r]];
      std::uint32_t e = r + 1;
      while (e < rows && panel_of[f.row_index[f.col_ptr[first] + e]] == target) ++e;
      ISONEEDLE_ASSERT(e - r <= panel_width, "an update pair has at most a target panel's rows");
      updates.push_back({target, r, e});
      r = e;
    }
    update_ptr[k + 1] = static_cast<std::uint32_t>(updates.size());
    for (std::uint32_t r = 0; r < rows; r += panel_width)
      inverse_runs.insert(inverse_runs.end(), {first, size, r, std::min(r + panel_width, rows)});
  }
  // The backward solve of the correction: every panel, by height (leaves 0), from the root down,
  // cut into blocks of columns (the columns of a panel are independent there).
  std::vector<std::uint32_t> height(panels.size(), 0);
  std::uint32_t levels = 0;
  for (std::size_t k = 0; k < panels.size(); ++k) {
    levels = std::max(levels, height[k] + 1);
    if (panel_parent[k] >= 0) height[panel_parent[k]] = std::max(height[panel_parent[k]], height[k] + 1);
  }
  std::vector<std::vector<std::uint32_t>> by_height(levels);
  for (std::size_t k = 0; k < panels.size(); ++k) by_height[height[k]].push_back(static_cast<std::uint32_t>(k));
  backward_level_begin.assign(1, 0);
  for (std::uint32_t h = levels; h-- > 0;) {
    for (const std::uint32_t k : by_height[h])
      for (std::uint32_t c = 0; c < panels[k].size; c += backward_columns)
        backward_blocks.insert(backward_blocks.end(),
                               {panels[k].first, panels[k].size, c, std::min(c + backward_columns, panels[k].size)});
    backward_level_begin.push_back(static_cast<std::uint32_t>(backward_blocks.size() / 4));
  }
}

bool FactorPlan::has_pattern_of(const SparseFactor& f) const {
  return n == f.n && col_ptr == f.col_ptr && row_index == f.row_index && perm == f.perm;
}

bool RowPlan::built_for(const SparseMatrix& H, const SparseMatrix& H_O, const RowPlanOptions& o) const {
  auto same_array = [](const std::vector<int>& v, const int* p, std::size_t len) {
    return v.size() == len && std::equal(v.begin(), v.end(), p);
  };
  return m_valid && m == H.rows() && k == H_O.rows() && o.column_order == m_options.column_order &&
         o.task_columns == m_options.task_columns && o.task_rows == m_options.task_rows && o.schedule == m_options.schedule &&
         o.elimination_order == m_options.elimination_order &&
         same_array(m_h_outer, H.outerIndexPtr(), static_cast<std::size_t>(H.outerSize()) + 1) &&
         same_array(m_h_inner, H.innerIndexPtr(), static_cast<std::size_t>(H.nonZeros())) &&
         same_array(m_ho_outer, H_O.outerIndexPtr(), static_cast<std::size_t>(H_O.outerSize()) + 1) &&
         same_array(m_ho_inner, H_O.innerIndexPtr(), static_cast<std::size_t>(H_O.nonZeros()));
}

void RowPlan::build(const FactorPlan& f, const SparseMatrix& H, const SparseMatrix& H_O, const RowPlanOptions& options) {
  ISONEEDLE_ASSERT(H.isCompressed() && H_O.isCompressed(), "RowPlan: H and H_O must be compressed");
  ISONEEDLE_ASSERT(H.cols() == f.n && (H_O.rows() == 0 || H_O.cols() == f.n), "RowPlan: H and H_O must have n columns");
  ISONEEDLE_ASSERT(options.task_columns >= 1 && options.task_rows >= 1, "RowPlan: task columns and rows must be at least 1");
  m_valid = false;
  m_options = options;
  m = H.rows();
  k = H_O.rows();
  order_columns(f, H, H_O, options.column_order);
  walk_reaches(f, options.elimination_order, options.schedule);
  if (options.schedule) build_schedule(f);
  m_h_outer.assign(H.outerIndexPtr(), H.outerIndexPtr() + H.outerSize() + 1);
  m_h_inner.assign(H.innerIndexPtr(), H.innerIndexPtr() + H.nonZeros());
  m_ho_outer.assign(H_O.outerIndexPtr(), H_O.outerIndexPtr() + H_O.outerSize() + 1);
  m_ho_inner.assign(H_O.innerIndexPtr(), H_O.innerIndexPtr() + H_O.nonZeros());
  m_valid = true;
}

void RowPlan::order_columns(const FactorPlan& f, const SparseMatrix& H, const SparseMatrix& H_O, SolveColumnOrder order) {
  const std::size_t cols = static_cast<std::size_t>(m + k);
  const std::size_t nnz_h = static_cast<std::size_t>(H.nonZeros());
  const std::size_t nnz_o = static_cast<std::size_t>(H_O.nonZeros());
  // The column of each row (docs/gpu.md "The level schedule", step 0): with the tree order, the rows of H and
  // then those of H_O, each stably sorted by their lowest column of L (every column's reach is the
  // union of root paths from its nonzeros, and L is postordered: rows whose lowest columns are
  // close lie in one small subtree and share most of their reach). The rows of H stay the first m
  // columns, so the Gram pass still tells W from W_O.
  column_of_row.resize(cols);
  std::iota(column_of_row.begin(), column_of_row.end(), 0u);
  if (order == SolveColumnOrder::tree) {
    m_lowest.assign(cols, static_cast<std::uint32_t>(f.n));  // a row without nonzeros: last
    auto lowest_of = [&](const SparseMatrix& M, Index row_offset) {
      for (Index j = 0; j < M.outerSize(); ++j)
        for (int p = M.outerIndexPtr()[j]; p < M.outerIndexPtr()[j + 1]; ++p) {
          std::uint32_t& l = m_lowest[row_offset + M.innerIndexPtr()[p]];
          l = std::min(l, static_cast<std::uint32_t>(f.inverse_perm[j]));
        }
    };
    lowest_of(H, 0);
    lowest_of(H_O, m);
    m_row_at.resize(cols);  // column → row
    std::iota(m_row_at.begin(), m_row_at.end(), 0u);
    // Stable by the row's index (std::sort: stable_sort would allocate every step).
    auto by_lowest = [&](std::uint32_t a, std::uint32_t b) { return m_lowest[a] < m_lowest[b] || (m_lowest[a] == m_lowest[b] && a < b); };
    std::sort(m_row_at.begin(), m_row_at.begin() + m, by_lowest);
    std::sort(m_row_at.begin() + m, m_row_at.end(), by_lowest);
    for (std::size_t c = 0; c < cols; ++c) column_of_row[m_row_at[c]] = static_cast<std::uint32_t>(c);
  }
  // Rows of [H; H_O] as columns of P [Hᵀ H_Oᵀ] (counting sort by column).
  h_ptr.assign(cols + 1, 0);
  for (std::size_t p = 0; p < nnz_h; ++p) ++h_ptr[column_of_row[H.innerIndexPtr()[p]] + 1];
  for (std::size_t p = 0; p < nnz_o; ++p) ++h_ptr[column_of_row[m + H_O.innerIndexPtr()[p]] + 1];
  for (std::size_t c = 0; c < cols; ++c) h_ptr[c + 1] += h_ptr[c];
  h_index.resize(nnz_h + nnz_o);
  value_slot.resize(nnz_h + nnz_o);
  m_next.assign(h_ptr.begin(), h_ptr.end() - 1);
  auto place = [&](const SparseMatrix& M, Index row_offset, std::size_t slot_offset) {
    for (Index j = 0; j < M.outerSize(); ++j)
      for (int p = M.outerIndexPtr()[j]; p < M.outerIndexPtr()[j + 1]; ++p) {
        const std::uint32_t pos = m_next[column_of_row[row_offset + M.innerIndexPtr()[p]]]++;
        h_index[pos] = static_cast<std::uint32_t>(f.inverse_perm[j]);  // (P h)_k = h[perm[k]]
        value_slot[slot_offset + p] = pos;
      }
  };
  place(H, 0, 0);
  place(H_O, m, nnz_h);
}

void RowPlan::walk_reaches(const FactorPlan& f, bool elimination_order, bool schedule) {
  const std::size_t cols = static_cast<std::size_t>(m + k);
  m_columns = static_cast<std::uint32_t>(cols);
  chunks = (m_columns + m_options.task_columns - 1) / m_options.task_columns;
  const std::size_t panels = f.panels.size();
  m_panel_mark.assign(panels, -1);
  m_panel_entry.resize(panels);
  m_height.assign(panels, -1);
  if (schedule) m_touched.assign(panels * chunks, 0);  // touched[panel * chunks + chunk]
  reach_ptr.assign(cols + 1, 0);
  reach.clear();
  order_ptr.assign(elimination_order ? cols + 1 : 0, 0);
  order.clear();
  Walk w{m_panel_mark, m_panel_entry, m_reached, elimination_order ? &m_walk : nullptr, elimination_order ? &m_segments : nullptr};
  for (std::size_t c = 0; c < cols; ++c) {
    m_reached.clear();
    m_walk.clear();
    m_segments.clear();
    walk_column(f, h_index.data() + h_ptr[c], h_ptr[c + 1] - h_ptr[c], static_cast<std::int32_t>(c), w);
    std::sort(m_reached.begin(), m_reached.end());  // panels are numbered in column order
    for (const std::uint32_t panel : m_reached) {
      for (std::uint32_t t = m_panel_entry[panel]; t < f.panels[panel].size; ++t) reach.push_back(f.panels[panel].first + t);
      m_height[panel] = 0;  // active
      if (schedule) m_touched[std::size_t{panel} * chunks + c / m_options.task_columns] = 1;
    }
    reach_ptr[c + 1] = static_cast<std::uint32_t>(reach.size());
    if (elimination_order) {
      append_elimination_order(m_walk, m_segments, order);
      order_ptr[c + 1] = static_cast<std::uint32_t>(order.size());
    }
  }
  // The active panels (those holding a reach node: every column's reach is a union of root paths,
  // so the set is closed under parents) and their rows.
  active_panels = 0;
  active_rows.clear();
  for (std::size_t p = 0; p < panels; ++p) {
    if (m_height[p] < 0) continue;
    ++active_panels;
    for (std::uint32_t t = 0; t < f.panels[p].size; ++t) active_rows.push_back(f.panels[p].first + t);
  }
}

std::uint32_t RowPlan::sort_active_panels(const FactorPlan& f) {
  const std::size_t panels = f.panels.size();
  // The heights of the active panels in the tree they form: a panel's height exceeds its
  // children's, so the panels of one height are independent (docs/gpu.md).
  std::uint32_t levels = 0;
  for (std::size_t p = 0; p < panels; ++p) {  // ascending: children before parents
    if (m_height[p] < 0) continue;
    levels = std::max(levels, static_cast<std::uint32_t>(m_height[p]) + 1);
    const std::int32_t up = f.panel_parent[p];
    if (up >= 0) m_height[up] = std::max(m_height[up], m_height[p] + 1);
  }
  // Tasks per level, each a column chunk of at most task_columns columns: the level's diagonal
  // pairs (one task each), then its update pairs grouped by target panel (one task per target,
  // its sources in ascending order; a task's pairs run one after the other: no two tasks of a
  // level write the same entries). A chunk none of whose columns reaches a panel skips it: its
  // y there is zero (every reach is closed under ancestors), and no Gram entry reads its x there
  // (`touched`, filled with the reaches).
  // The chunks that reach each active panel, so the loops below visit only those. A chunk that
  // reaches a source panel reaches its target (an ancestor) too: the target's list holds the source's.
  m_touch_ptr.assign(panels + 1, 0);
  m_touch_chunks.clear();
  for (std::size_t p = 0; p < panels; ++p) {
    if (m_height[p] >= 0)
      for (std::uint32_t c = 0; c < chunks; ++c)
        if (m_touched[p * chunks + c] != 0) m_touch_chunks.push_back(c);
    m_touch_ptr[p + 1] = static_cast<std::uint32_t>(m_touch_chunks.size());
  }

  // The active panels by height, ascending within a height (a counting sort).
  m_height_ptr.assign(levels + 1, 0);
  for (std::size_t p = 0; p < panels; ++p)
    if (m_height[p] >= 0) ++m_height_ptr[m_height[p] + 1];
  std::partial_sum(m_height_ptr.begin(), m_height_ptr.end(), m_height_ptr.begin());
  m_active_by_height.resize(active_panels);
  m_next.assign(m_height_ptr.begin(), m_height_ptr.end() - 1);
  for (std::size_t p = 0; p < panels; ++p)
    if (m_height[p] >= 0) m_active_by_height[m_next[m_height[p]]++] = static_cast<std::uint32_t>(p);
  return levels;
}

void RowPlan::build_schedule(const FactorPlan& f) {
  const std::size_t panels = f.panels.size();
  const std::uint32_t task_columns = m_options.task_columns, task_rows = m_options.task_rows;
  const std::uint32_t levels = sort_active_panels(f);
  auto chunk_touches = [&](std::uint32_t panel, std::uint32_t chunk) { return m_touched[std::size_t{panel} * chunks + chunk] != 0; };
  auto chunks_of = [&](std::uint32_t panel) {
    return std::span<const std::uint32_t>(m_touch_chunks.data() + m_touch_ptr[panel], m_touch_chunks.data() + m_touch_ptr[panel + 1]);
  };
  pairs.clear();
  tasks.clear();
  // The one-dispatch schedule (compliance_forward_solve.comp, DATAFLOW): key 1 + panel · chunks +
  // chunk counts the update tasks into that panel's rows for that chunk; an update task waits for
  // those of the levels below (landed[key] at its level's start) and raises its key, and a pair
  // waits for its source's key to reach all of them (its value is filled in after the last level).
  // A pair is (f, s, a, b, col_ptr[f], rows of column f, wait key, wait value): what the shader
  // needs before its waits, in two loads.
  key_count = 1 + static_cast<std::uint32_t>(panels) * chunks;
  sync.clear();
  m_landed.assign(key_count, 0);
  auto pair_count = [&] { return static_cast<std::uint32_t>(pairs.size() / k_pair_words); };
  auto add_pair = [&](std::uint32_t panel, std::uint32_t a, std::uint32_t b, std::uint32_t chunk) {
    const std::uint32_t first = f.panels[panel].first;
    const auto begin = static_cast<std::uint32_t>(f.col_ptr[first]), rows = static_cast<std::uint32_t>(f.col_ptr[first + 1]) - begin;
    pairs.insert(pairs.end(), {first, f.panels[panel].size, a, b, begin, rows, key_of(panel, chunk), 0});
  };
  auto add_task = [&](std::uint32_t pair_begin, std::uint32_t chunk, std::int64_t target) {
    const std::uint32_t c0 = chunk * task_columns;
    tasks.insert(tasks.end(), {pair_begin, pair_count(), c0, std::min(c0 + task_columns, m_columns)});
    if (target < 0) {
      sync.insert(sync.end(), {0, 0, 0, 0});  // a diagonal task raises nothing
    } else {
      const std::uint32_t key = key_of(static_cast<std::uint32_t>(target), chunk);
      sync.insert(sync.end(), {key, m_landed[key], key, 0});
    }
  };
  level_begin.assign(1, 0);
  for (std::uint32_t h = 0; h < levels; ++h) {
    m_hits.clear();
    for (const std::uint32_t p : std::span(m_active_by_height).subspan(m_height_ptr[h], m_height_ptr[h + 1] - m_height_ptr[h])) {
      for (std::uint32_t a = 0; a < f.panels[p].size; a += task_rows)  // its rows in blocks of task_rows
        for (const std::uint32_t c : chunks_of(p)) {
          const std::uint32_t diagonal = pair_count();
          add_pair(p, a, std::min(a + task_rows, f.panels[p].size), c);
          add_task(diagonal, c, -1);
        }
      for (std::uint32_t u = f.update_ptr[p]; u < f.update_ptr[p + 1]; ++u) m_hits.push_back({f.updates[u].target, p, u, f.updates[u].a});
    }
    // By target, then in the order they came (source, then update; std::sort: no buffer to allocate).
    std::sort(m_hits.begin(), m_hits.end(), [](const Hit& x, const Hit& y) {
      return x.target != y.target ? x.target < y.target : x.source != y.source ? x.source < y.source : x.update < y.update;
    });
    for (std::size_t g = 0; g < m_hits.size();) {
      std::size_t e = g;
      while (e < m_hits.size() && m_hits[e].target == m_hits[g].target) ++e;
      // The target's rows in blocks of task_rows: one task per block and chunk, with each source's
      // rows that fall into the block (a source's below rows ascend, so they are one range, and the
      // blocks take them in turn).
      const FactorPanel& target = f.panels[m_hits[g].target];
      for (std::uint32_t block = 0; block * task_rows < target.size; ++block) {
        m_in_block.clear();
        for (std::size_t t = g; t < e; ++t) {
          Hit& hit = m_hits[t];
          const std::uint32_t b_end = f.updates[hit.update].b;
          const int* below = f.row_index.data() + f.col_ptr[f.panels[hit.source].first];  // the source's rows, local
          std::uint32_t b = hit.next;
          while (b < b_end && (static_cast<std::uint32_t>(below[b]) - target.first) / task_rows == block) ++b;
          if (b > hit.next) m_in_block.push_back({hit.source, hit.next, b});
          hit.next = b;
        }
        for (const std::uint32_t c : chunks_of(m_hits[g].target)) {
          const std::uint32_t pair_begin = pair_count();
          for (const Range& r : m_in_block)
            if (chunk_touches(r.source, c)) add_pair(r.source, r.a, r.b, c);
          if (pair_count() > pair_begin) add_task(pair_begin, c, m_hits[g].target);
        }
      }
      g = e;
    }
    for (std::size_t t = level_begin.back(); t < tasks.size() / 4; ++t)  // this level's updates have landed
      if (sync[4 * t + 2] != 0) ++m_landed[sync[4 * t + 2]];
    level_begin.push_back(static_cast<std::uint32_t>(tasks.size() / 4));
  }
  for (std::size_t p = 0; p < pairs.size(); p += k_pair_words)  // after the last level: every update task of each key
    pairs[p + 7] = m_landed[pairs[p + 6]];
}

RowPlanStats RowPlan::stats() const {
  RowPlanStats out;
  out.columns = static_cast<std::size_t>(m + k);
  out.reach_nonzeros = reach.size();
  out.active_panels = active_panels;
  out.active_rows = active_rows.size();
  out.levels = level_begin.empty() ? 0 : level_begin.size() - 1;
  out.tasks = level_begin.empty() ? 0 : level_begin.back();
  out.pairs = pairs.size() / k_pair_words;
  // What the levels read and write from memory (compliance_forward_solve.comp): per pair its rows
  // of Q, its 32 bytes, the source's y (s × chunk), its rows' indices and y or x.
  // And the critical path: per level its longest task's chain, the entries of Q its longest row
  // sums pair after pair (a diagonal pair's last row b-1 sums b, an update row the source's s).
  // With one dispatch (DATAFLOW) a pair starts once its source's updates have finished and a task
  // once the updates of its rows from below have: its longest chain of waits and pairs, in the
  // same units (finish[key]: when the updates into key counted so far have all finished).
  std::vector<std::uint64_t> finish(key_count, 0), finish_next;
  for (std::size_t h = 0; h + 1 < level_begin.size(); ++h) {
    SolveLevel level{.tasks = level_begin[h + 1] - level_begin[h]};
    finish_next = finish;
    for (std::size_t t = 4 * std::size_t{level_begin[h]}; t < 4 * std::size_t{level_begin[h + 1]}; t += 4) {
      const std::uint64_t chunk = tasks[t + 3] - tasks[t + 2];
      const std::uint32_t* sy = &sync[t];
      std::uint64_t chain = 0, at = finish[sy[0]];
      for (std::uint32_t p = tasks[t]; p < tasks[t + 1]; ++p) {
        const std::uint32_t* pair = &pairs[std::size_t{k_pair_words} * p];
        const std::uint64_t ps = pair[1], a = pair[2], b = pair[3];
        const bool diagonal = a < ps;
        const std::uint64_t q_entries = diagonal ? (b * (b + 1) - a * (a + 1)) / 2 : (b - a) * ps;  // rows a..b-1 of Q
        const std::uint64_t rows = b - a;
        out.bytes += 8 * q_entries + 4 * k_pair_words + 8 * ps * chunk + (diagonal ? 8 * rows * chunk : 4 * rows + 16 * rows * chunk);
        const std::uint64_t steps = diagonal ? b : ps;  // the pair's longest row's entries of Q
        chain += steps;
        at = std::max(at, finish[pair[6]]) + steps;
      }
      if (chain > level.chain) level = {.tasks = level.tasks, .chain = chain, .pairs = tasks[t + 1] - tasks[t]};
      if (sy[2] != 0) finish_next[sy[2]] = std::max(finish_next[sy[2]], at);
      out.dataflow_critical_path = std::max(out.dataflow_critical_path, at);
    }
    finish.swap(finish_next);
    out.critical_path += level.chain;
    out.levels_detail.push_back(level);
  }
  return out;
}

std::vector<int> elimination_reach(const FactorPlan& f, std::span<const int> start) {
  std::vector<std::uint32_t> starts;
  for (const int s : start) {
    ISONEEDLE_ASSERT(s >= 0 && s < f.n, "elimination_reach: start row out of range");
    starts.push_back(static_cast<std::uint32_t>(s));
  }
  std::vector<std::int32_t> mark(f.panels.size(), -1);
  std::vector<std::uint32_t> entry(f.panels.size(), 0), reached, walk, segments, order;
  Walk w{mark, entry, reached, &walk, &segments};
  walk_column(f, starts.data(), starts.size(), 0, w);
  append_elimination_order(walk, segments, order);
  return {order.begin(), order.end()};
}

}  // namespace isoneedle
