#include "isoneedle/core/needle.hpp"

#include <cmath>
#include <numbers>
#include <string>

#include "isoneedle/core/error.hpp"

namespace isoneedle {

void validate(const NeedleParameters& needle, const std::string& where) {
  if (!std::isfinite(needle.length) || needle.length <= 0.0)
    throw InputError(where + ".length", "must be finite and > 0 m, got " + std::to_string(needle.length));
  if (needle.edges < 1) throw InputError(where + ".edges", "must be >= 1, got " + std::to_string(needle.edges));
  validate(needle.section, where + ".section");
}

Edges chain_edges(int n_edges) {
  if (n_edges < 1) throw InputError("chain", "edge count must be >= 1, got " + std::to_string(n_edges));
  Edges edges(n_edges, 2);
  for (int i = 0; i < n_edges; ++i) {
    edges(i, 0) = i;
    edges(i, 1) = i + 1;
  }
  return edges;
}

ObjectState straight_needle_state(const Vec3& base, const Vec3& direction, const NeedleParameters& needle) {
  validate(needle);
  if (!base.allFinite()) throw InputError("needle base", "position is not finite");
  const double n = direction.norm();
  if (!std::isfinite(n) || n < 1e-12) throw InputError("needle direction", "must be a finite non-zero vector");
  const Vec3 axis = direction / n;
  Quat frame = Quat::FromTwoVectors(Vec3::UnitX(), axis);
  if (axis.x() < -1.0 + 1e-12) frame = Quat(Eigen::AngleAxisd(std::numbers::pi, Vec3::UnitZ()));  // antiparallel: half turn
  frame.normalize();
  ObjectState state;
  const int nodes = needle.edges + 1;
  state.positions.resize(nodes, 3);
  state.orientations.assign(static_cast<std::size_t>(nodes), frame);
  const double step = needle.length / needle.edges;
  for (int i = 0; i < nodes; ++i) state.positions.row(i) = (base + (i * step) * axis).transpose();
  state.velocity = VectorX::Zero(6 * nodes);
  return state;
}

CorotationalBeams needle_beams(const ObjectState& rest, const NeedleParameters& needle, BeamTangent tangent) {
  validate(needle);
  return CorotationalBeams(rest, chain_edges(needle.edges), needle.section, tangent);
}

}  // namespace isoneedle
