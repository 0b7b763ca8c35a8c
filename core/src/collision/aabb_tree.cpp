#include "isoneedle/core/collision/aabb_tree.hpp"

#include <algorithm>
#include <cmath>

namespace isoneedle {

double segment_box_entry(const Vec3& p0, const Vec3& d, const Aabb& b, double margin) {
  constexpr double inf = std::numeric_limits<double>::infinity();
  double t_enter = 0.0, t_exit = 1.0;
  for (int i = 0; i < 3; ++i) {
    const double lo = b.lo[i] - margin, hi = b.hi[i] + margin;
    if (d[i] == 0.0) {
      if (p0[i] < lo || p0[i] > hi) return inf;
      continue;
    }
    double t0 = (lo - p0[i]) / d[i], t1 = (hi - p0[i]) / d[i];
    if (t0 > t1) std::swap(t0, t1);
    t_enter = std::max(t_enter, t0);
    t_exit = std::min(t_exit, t1);
    if (!(t_enter <= t_exit)) return inf;
  }
  return t_enter;
}

void AabbTree::build(const std::vector<Aabb>& boxes) {
  const int n = static_cast<int>(boxes.size());
  m_order.resize(boxes.size());
  for (int i = 0; i < n; ++i) m_order[static_cast<std::size_t>(i)] = i;
  m_nodes.clear();
  if (n == 0) return;
  m_nodes.reserve(static_cast<std::size_t>(2 * (n / k_leaf_size + 1)));
  std::vector<Vec3> centroids(boxes.size());
  for (std::size_t i = 0; i < boxes.size(); ++i) centroids[i] = 0.5 * (boxes[i].lo + boxes[i].hi);
  build_node(boxes, centroids, 0, n);
}

int AabbTree::build_node(const std::vector<Aabb>& boxes, const std::vector<Vec3>& centroids, int begin, int end) {
  const int id = static_cast<int>(m_nodes.size());
  m_nodes.emplace_back();
  Aabb box, centroid_box;
  for (int i = begin; i < end; ++i) {
    const auto p = static_cast<std::size_t>(m_order[static_cast<std::size_t>(i)]);
    box.extend(boxes[p]);
    centroid_box.extend(centroids[p]);
  }
  m_nodes[static_cast<std::size_t>(id)].box = box;
  m_nodes[static_cast<std::size_t>(id)].begin = begin;
  m_nodes[static_cast<std::size_t>(id)].end = end;
  if (end - begin <= k_leaf_size) return id;
  int axis = 0;
  (centroid_box.hi - centroid_box.lo).maxCoeff(&axis);
  const int mid = begin + (end - begin) / 2;
  // (coordinate, index) is a strict total order: the split is the same on every run and platform.
  std::nth_element(m_order.begin() + begin, m_order.begin() + mid, m_order.begin() + end, [&](int a, int b) {
    const double ca = centroids[static_cast<std::size_t>(a)][axis], cb = centroids[static_cast<std::size_t>(b)][axis];
    return ca < cb || (ca == cb && a < b);
  });
  const int left = build_node(boxes, centroids, begin, mid);
  const int right = build_node(boxes, centroids, mid, end);
  m_nodes[static_cast<std::size_t>(id)].left = left;
  m_nodes[static_cast<std::size_t>(id)].right = right;
  return id;
}

void AabbTree::refit(const std::vector<Aabb>& boxes) {
  ISONEEDLE_ASSERT(boxes.size() == m_order.size(), "refit needs as many boxes as the tree was built with");
  // Preorder storage: children follow their parent, so a reverse sweep sees children first.
  for (std::size_t k = m_nodes.size(); k-- > 0;) {
    Node& n = m_nodes[k];
    Aabb box;
    if (n.left < 0) {
      for (int i = n.begin; i < n.end; ++i) box.extend(boxes[static_cast<std::size_t>(m_order[static_cast<std::size_t>(i)])]);
    } else {
      box = m_nodes[static_cast<std::size_t>(n.left)].box;
      box.extend(m_nodes[static_cast<std::size_t>(n.right)].box);
    }
    n.box = box;
  }
}

}  // namespace isoneedle
