#pragma once
/// Bounding-volume hierarchy of axis-aligned boxes, the spatial acceleration shared by
/// TetrahedronLocator and SurfaceProximity. Built once (median split along the longest axis of
/// the primitive centroids, ≤ 4 primitives per leaf), refitted in O(#primitives) without
/// allocation when the primitives move (van den Bergen, "Efficient collision detection of complex
/// deformable models using AABB trees", J. Graphics Tools 2(4), 1997: refitting instead of
/// rebuilding keeps deformable-body queries cheap). Queries do not allocate.
#include <array>
#include <limits>
#include <vector>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// Axis-aligned box [lo, hi] (units of the positions it bounds). An empty box has lo = +∞, hi = −∞.
struct Aabb {
  Vec3 lo = Vec3::Constant(std::numeric_limits<double>::infinity());
  Vec3 hi = Vec3::Constant(-std::numeric_limits<double>::infinity());

  void extend(const Vec3& p) {
    lo = lo.cwiseMin(p);
    hi = hi.cwiseMax(p);
  }
  void extend(const Aabb& b) {
    lo = lo.cwiseMin(b.lo);
    hi = hi.cwiseMax(b.hi);
  }
  /// True when p lies in the box grown by `margin` on every side.
  bool contains(const Vec3& p, double margin) const {
    return (p.array() >= lo.array() - margin).all() && (p.array() <= hi.array() + margin).all();
  }
  /// Squared Euclidean distance from p to the box (0 inside).
  double squared_distance(const Vec3& p) const {
    const Vec3 d = (lo - p).cwiseMax(p - hi).cwiseMax(0.0);
    return d.squaredNorm();
  }
  /// Largest side length.
  double max_extent() const { return (hi - lo).maxCoeff(); }
};

/// Entry parameter t ∈ [0, 1] of segment p0 + t d into box b grown by `margin` (slab method,
/// Kay & Kajiya 1986), or +∞ when the segment misses it.
double segment_box_entry(const Vec3& p0, const Vec3& d, const Aabb& b, double margin);

/// Static-topology AABB tree over a fixed number of primitives (their boxes given by index).
class AabbTree {
public:
  /// Builds the hierarchy over `boxes` (one per primitive, #P ≥ 0). Deterministic: centroids are
  /// ordered by (coordinate, primitive index), a strict total order.
  void build(const std::vector<Aabb>& boxes);
  /// Recomputes every node box from the primitive boxes (same count as at build), O(#P), no
  /// allocation.
  void refit(const std::vector<Aabb>& boxes);
  /// Number of primitives.
  Index size() const { return static_cast<Index>(m_order.size()); }
  /// Root box (empty when there are no primitives).
  Aabb bounds() const { return m_nodes.empty() ? Aabb{} : m_nodes.front().box; }

  /// Branch-and-bound traversal. `node_cost(const Aabb&) → double` is a lower bound of the cost
  /// of any primitive inside the box (+∞ to prune); subtrees whose cost exceeds `bound` (read
  /// again at every step, so `visit` may lower it) are skipped; `visit(Index primitive)` is called
  /// for the primitives of every leaf reached, cheaper child first.
  template <class NodeCost, class Visit>
  void search(NodeCost&& node_cost, Visit&& visit, const double& bound) const {
    if (m_nodes.empty()) return;
    struct Entry {
      int node;
      double cost;
    };
    std::array<Entry, k_max_stack> stack{};
    std::size_t top = 0;
    const double root_cost = node_cost(m_nodes[0].box);
    if (!(root_cost <= bound)) return;
    stack[top++] = {0, root_cost};
    while (top > 0) {
      const Entry e = stack[--top];
      if (!(e.cost <= bound)) continue;
      const Node& n = m_nodes[static_cast<std::size_t>(e.node)];
      if (n.left < 0) {
        for (int i = n.begin; i < n.end; ++i) visit(static_cast<Index>(m_order[static_cast<std::size_t>(i)]));
        continue;
      }
      const double cl = node_cost(m_nodes[static_cast<std::size_t>(n.left)].box);
      const double cr = node_cost(m_nodes[static_cast<std::size_t>(n.right)].box);
      ISONEEDLE_ASSERT(top + 2 <= k_max_stack, "AABB tree deeper than its traversal stack");
      // Push the more expensive child first so the cheaper one is explored first (tighter bounds).
      const bool left_first = cl <= cr;
      const Entry near{left_first ? n.left : n.right, left_first ? cl : cr};
      const Entry far{left_first ? n.right : n.left, left_first ? cr : cl};
      if (far.cost <= bound) stack[top++] = far;
      if (near.cost <= bound) stack[top++] = near;
    }
  }

private:
  static constexpr std::size_t k_max_stack = 128;
  static constexpr int k_leaf_size = 4;
  struct Node {
    Aabb box;
    int left = -1;   ///< child node index, −1 for a leaf
    int right = -1;  ///< child node index, −1 for a leaf
    int begin = 0;   ///< first entry of m_order covered
    int end = 0;     ///< one past the last entry of m_order covered
  };
  int build_node(const std::vector<Aabb>& boxes, const std::vector<Vec3>& centroids, int begin, int end);

  std::vector<Node> m_nodes;  ///< preorder: a child always follows its parent
  std::vector<int> m_order;   ///< primitive indices, grouped by leaf
};

}  // namespace isoneedle
