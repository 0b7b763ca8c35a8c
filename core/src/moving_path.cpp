#include "isoneedle/core/moving_path.hpp"

#include <algorithm>
#include <cmath>
#include <string>

#include "isoneedle/core/error.hpp"

namespace isoneedle {

namespace {
constexpr double min_length = 1e-9;  // m
}

PathPoint PathMotion::apply(const PathPoint& planned) const {
  return {start + scale * (rotation * (planned.point - planned_start)), rotation * planned.tangent};
}

MovingPath::MovingPath(std::vector<Vec3> planned, const std::string& where) : m_points(std::move(planned)) {
  if (m_points.size() < 2)
    throw InputError(where, "expected at least 2 points, got " + std::to_string(m_points.size()));
  m_arc.assign(m_points.size(), 0.0);
  for (std::size_t k = 0; k < m_points.size(); ++k) {
    if (!m_points[k].allFinite()) throw InputError(where + "/" + std::to_string(k), "expected a finite point");
    if (k == 0) continue;
    const double len = (m_points[k] - m_points[k - 1]).norm();
    if (len < min_length)
      throw InputError(where + "/" + std::to_string(k),
                       "expected a point at least 1e-9 m from the previous one (a zero-length segment has no tangent)");
    m_arc[k] = m_arc[k - 1] + len;
  }
  m_length = m_arc.back();
  if ((m_points.back() - m_points.front()).norm() < min_length)
    throw InputError(where, "expected the last point to differ from the first (the path's chord pins it at both ends)");
}

Vec3 MovingPath::point_at(double s) const {
  if (s <= 0) return m_points[0] + s * (m_points[1] - m_points[0]).normalized();
  s = std::min(s, m_length);
  const auto it = std::upper_bound(m_arc.begin(), m_arc.end(), s);
  const std::size_t k = std::min<std::size_t>(static_cast<std::size_t>(it - m_arc.begin()), m_points.size() - 1) - 1;
  const double len = m_arc[k + 1] - m_arc[k];
  return m_points[k] + ((s - m_arc[k]) / len) * (m_points[k + 1] - m_points[k]);
}

PathPoint MovingPath::planned_at(double s, double chord) const {
  s = std::clamp(s, 0.0, m_length);
  PathPoint p;
  p.point = point_at(s);
  if (chord > 0) {
    p.tangent = (p.point - point_at(s - chord)).normalized();
  } else {
    // The segment holding s (at a vertex, the segment after it; at the end, the last one).
    const auto it = std::upper_bound(m_arc.begin(), m_arc.end(), s);
    const std::size_t k = std::min<std::size_t>(static_cast<std::size_t>(it - m_arc.begin()), m_points.size() - 1) - 1;
    p.tangent = (m_points[k + 1] - m_points[k]).normalized();
  }
  return p;
}

PathMotion MovingPath::motion(const Vec3& start, const Vec3& end) const {
  const Vec3 planned_chord = m_points.back() - m_points.front();
  const Vec3 chord = end - start;
  if (!chord.allFinite() || chord.norm() < min_length)
    throw NumericalError("moving path: the path's end reached its entry point (chord " +
                         std::to_string(chord.norm()) + " m); expected them apart");
  PathMotion m;
  m.planned_start = m_points.front();
  m.start = start;
  m.scale = chord.norm() / planned_chord.norm();
  m.rotation = Quat::FromTwoVectors(planned_chord, chord);
  return m;
}

PathPoint MovingPath::at(double s, const Vec3& start, const Vec3& end, double chord) const {
  return motion(start, end).apply(planned_at(s, chord));
}

}  // namespace isoneedle
