#pragma once
/// The planned trajectory as a moving, deformable path (paper §III-A: "a predefined trajectory path,
/// considered moving and deformable"; docs/inverse_control.md "The moving path").
///
/// The path is planned as a polyline P(s) (arc length s ∈ [0, L]) from the entry point P(0) to the
/// target point P(L) (the tumour). During the run both ends move: the entry with the RCM point, the
/// end with the tumour's material point (or a measured target). The path follows them by the
/// similarity that takes the planned chord P(0) → P(L) to the current chord `start` → `end`:
///
///   P_t(s) = start + σ R (P(s) − P(0)),   σ = ‖end − start‖ / ‖P(L) − P(0)‖,
///
/// R the smallest rotation taking the planned chord direction to the current one. So the moving
/// path passes through `start` and `end` exactly, keeps its shape (a straight path stays the
/// segment start → end), and its tangents turn with it. The target moving along the path at arc
/// length s of the planned path keeps its arc fraction s / L.
#include <string>
#include <vector>

#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// A point of a path and its unit tangent (direction of increasing s).
struct PathPoint {
  Vec3 point = Vec3::Zero();
  Vec3 tangent = Vec3::UnitZ();
};

/// The similarity taking the planned path to the current one (see the file comment).
struct PathMotion {
  Vec3 planned_start = Vec3::Zero();
  Vec3 start = Vec3::Zero();
  double scale = 1.0;
  Quat rotation = Quat::Identity();
  /// P_t = start + σ R (p − P(0)) and R t.
  PathPoint apply(const PathPoint& planned) const;
};

class MovingPath {
public:
  /// `planned`: ≥ 2 finite points, consecutive points ≥ 1e-9 m apart, first ≠ last. InputError
  /// naming `where` (e.g. "scenario.jsonc:/trajectory/points") and the offending point otherwise.
  MovingPath(std::vector<Vec3> planned, const std::string& where);

  const std::vector<Vec3>& planned() const { return m_points; }
  /// L, the planned arc length (m).
  double length() const { return m_length; }

  /// The planned point at arc length s (clamped to [0, L]) with its tangent. With chord > 0 the
  /// tangent is the direction of the chord P(s) − P(s − chord) instead of the polyline's segment:
  /// compared with a needle element of the same length (θ₁ uses the tip element's chord), a needle
  /// lying on the path then has no angle error, where the polyline's segment tangent differs from
  /// the element's chord by up to half the turn over the element. Before the entry (s − chord < 0)
  /// the path is extended backwards along its first segment.
  PathPoint planned_at(double s, double chord = 0.0) const;

  /// The motion that pins P(0) at `start` and P(L) at `end`. NumericalError when the current chord
  /// is shorter than 1e-9 m (the target reached the entry point).
  PathMotion motion(const Vec3& start, const Vec3& end) const;

  /// motion(start, end).apply(planned_at(s, chord)).
  PathPoint at(double s, const Vec3& start, const Vec3& end, double chord = 0.0) const;

private:
  Vec3 point_at(double s) const;  // s clamped to [0, L]; s < 0 extends the first segment
  std::vector<Vec3> m_points;
  std::vector<double> m_arc;  // arc length at each point
  double m_length = 0;
};

}  // namespace isoneedle
