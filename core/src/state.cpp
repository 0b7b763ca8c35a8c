#include "isoneedle/core/state.hpp"

#include <cmath>

#include "isoneedle/core/assert.hpp"

namespace isoneedle {

Quat rotation_vector_to_quaternion(const Vec3& theta) {
  const double angle = theta.norm();
  // sin(a/2)/a by its series near zero keeps the map smooth (and exact to rounding).
  const double s = angle < 1e-8 ? 0.5 - angle * angle / 48.0 : std::sin(0.5 * angle) / angle;
  return Quat(std::cos(0.5 * angle), s * theta.x(), s * theta.y(), s * theta.z());
}

Vec3 quaternion_to_rotation_vector(const Quat& q_in) {
  Quat q = q_in.normalized();
  if (q.w() < 0.0) q.coeffs() = -q.coeffs();  // shortest rotation, |θ| ≤ π
  const double s = q.vec().norm();
  if (s < 1e-12) return 2.0 * q.vec() / q.w();
  return 2.0 * std::atan2(s, q.w()) / s * q.vec();
}

void apply_increment(ObjectState& state, const Eigen::Ref<const VectorX>& dx) {
  ISONEEDLE_ASSERT(dx.size() == state.dof_count(), "increment size must equal dof_count()");
  const int d = state.dofs_per_node();
  for (Index i = 0; i < state.node_count(); ++i) {
    state.positions.row(i) += dx.segment<3>(i * d).transpose();
    if (d == 6) {
      Quat& q = state.orientations[static_cast<std::size_t>(i)];
      q = (rotation_vector_to_quaternion(dx.segment<3>(i * d + 3)) * q).normalized();
    }
  }
}

}  // namespace isoneedle
