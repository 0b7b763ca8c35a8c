#pragma once
/// Queries on the needle's centreline, the polyline through its beam nodes: the closest needle
/// point of every shaft coupling point, and arc-length parametrisation (tip travel, constraint
/// spacing). O(#nodes) per query, which is cheap for the ~14 needle nodes.
#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// A point on a polyline: point = nodes[segment] + s (nodes[segment + 1] − nodes[segment]).
struct PolylinePoint {
  Index segment = 0;      ///< segment index in [0, #nodes − 2]
  double s = 0.0;         ///< local parameter in [0, 1]
  Vec3 point;             ///< m
  double distance = 0.0;  ///< m: distance to the query point (0 for point_at_arc_length)
};

/// Closest point of the polyline through `nodes` (`#N by 3`, m, #N ≥ 2) to p: the minimum over
/// segments of closest_point_on_segment; ties go to the lowest segment index, so a point closest
/// to an interior node resolves to the end (s = 1) of the segment before it. ContractViolation for
/// #N < 2.
PolylinePoint closest_point_on_polyline(const Positions& nodes, const Vec3& p);

/// Arc length (m) from nodes[0] to `point`: Σ_{k < segment} |n_{k+1} − n_k| + s |n_{segment+1} − n_segment|.
double arc_length_of(const Positions& nodes, const PolylinePoint& point);

/// The polyline point at arc length `arc_length` (m) from nodes[0], clamped to [0, total length];
/// a length that falls on an interior node gives the end (s = 1) of the segment before it, 0 gives
/// segment 0 with s = 0. Zero-length segments are skipped. `distance` is 0.
PolylinePoint point_at_arc_length(const Positions& nodes, double arc_length);

/// Total arc length (m) of the polyline through `nodes`.
double polyline_length(const Positions& nodes);

}  // namespace isoneedle
