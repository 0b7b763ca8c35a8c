#pragma once
/// The kinematic state of one simulated object.
#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// Node state of one object. Tissue and skin nodes carry 3 DOFs (translation); needle nodes
/// carry 6 (translation, then rotation). Rotational DOF increments are rotation vectors in the
/// world frame: an increment dθ maps q to exp(dθ)·q (left multiplication).
///
/// DOF numbering of a state vector (force, velocity, increment): node i owns entries
/// [i*dofs_per_node(), (i+1)*dofs_per_node()), translation x,y,z first, then rotation x,y,z.
struct ObjectState {
  Positions positions;             ///< `#N by 3`, m
  std::vector<Quat> orientations;  ///< `#N` unit quaternions (node frames), or empty for 3-DOF objects
  VectorX velocity;                ///< `#N*dofs_per_node()`, m/s and rad/s (world frame)

  Index node_count() const { return positions.rows(); }
  int dofs_per_node() const { return orientations.empty() ? 3 : 6; }
  Index dof_count() const { return node_count() * dofs_per_node(); }
};

/// exp map of a rotation vector (rad) to a unit quaternion; exact for all angles.
Quat rotation_vector_to_quaternion(const Vec3& theta);
/// log map: the rotation vector (|θ| ≤ π) of a unit quaternion.
Vec3 quaternion_to_rotation_vector(const Quat& q);

/// Applies an increment `dx` (`dof_count()`: metres, and rotation vectors in rad) to `state`:
/// p_i += dx_i, q_i = exp(dθ_i) q_i (renormalised).
void apply_increment(ObjectState& state, const Eigen::Ref<const VectorX>& dx);

}  // namespace isoneedle
