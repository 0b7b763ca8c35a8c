#include "isoneedle/core/objectives.hpp"

#include <cmath>
#include <string>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {

namespace {

constexpr double kAngleSingularity = 1e-12;  // |sin θ| below which the unsigned angle has no gradient

void require_finite(const Vec3& v, const char* field) {
  if (!v.allFinite()) throw InputError(std::string("ObjectiveInputs.") + field, "must be finite");
}

/// normalize(d) with an InputError naming the direction if d is zero.
Vec3 unit_direction(const Vec3& d, const char* what) {
  const double n = d.norm();
  if (!(n > 0.0)) throw InputError(std::string("ObjectiveInputs.") + what, "zero-length direction");
  return d / n;
}

Index angle_size(const ObjectiveSet& s) { return s.signed_angles ? 2 : 1; }

void validate(const ObjectiveInputs& in, const ObjectiveSet& set) {
  require_finite(in.tip, "tip");
  require_finite(in.target, "target");
  if (set.tip_angle) {
    require_finite(in.tip_previous, "tip_previous");
    require_finite(in.target_tangent, "target_tangent");
    unit_direction(in.tip - in.tip_previous, "tip_previous (tip − tip_previous)");
    unit_direction(in.target_tangent, "target_tangent");
  }
  if (set.base_angle || set.rcm) {
    const Vec3 p = rcm_point(in, set);
    require_finite(p, set.rcm_follows_tissue ? "entry_tissue_point" : "entry_point");
    if (set.base_angle) {
      require_finite(in.base, "base");
      require_finite(in.base_next, "base_next");
      unit_direction(in.base_next - in.base, "base_next (base_next − base)");
      unit_direction(p - in.base, "entry_point (entry point − base)");
    }
    if (set.rcm) {
      if (in.needle_nodes.rows() < 2)
        throw InputError("ObjectiveInputs.needle_nodes", "at least 2 nodes are needed for the RCM projection");
      if (!in.needle_nodes.allFinite()) throw InputError("ObjectiveInputs.needle_nodes", "must be finite");
    }
  }
  if (set.signed_angles && (set.tip_angle || set.base_angle)) {
    require_finite(in.target_tangent, "target_tangent");
    unit_direction(in.target_tangent, "target_tangent");
  }
}

/// Rotation vector taking unit a to unit b, projected on the axes (u, v) ⟂ a: smooth at a = b
/// because θ/sin θ → 1 there.
Eigen::Vector2d signed_angle(const Vec3& a, const Vec3& b, const Vec3& tangent) {
  const Vec3 c = a.cross(b);
  const double s = c.norm();
  const double theta = std::atan2(s, a.dot(b));
  const double factor = s > 0.0 ? theta / s : 1.0;
  const Vec3 r = factor * c;
  const auto [u, v] = angle_axes(a, tangent);
  return {r.dot(u), r.dot(v)};
}

/// ∂θ/∂a and ∂θ/∂b of θ = ∠(a, b) for unit a, b (zero at the cone points θ ∈ {0, π}).
void angle_gradients(const Vec3& a, const Vec3& b, Vec3* grad_a, Vec3* grad_b) {
  const double c = a.dot(b);
  const double s = a.cross(b).norm();
  if (s < kAngleSingularity) {
    grad_a->setZero();
    grad_b->setZero();
    return;
  }
  *grad_b = -(a - c * b) / s;
  *grad_a = -(b - c * a) / s;
}

/// ∂(d/‖d‖)/∂d = (I − d̂d̂ᵀ)/‖d‖.
Mat3 normalize_jacobian(const Vec3& d) {
  const double n = d.norm();
  const Vec3 u = d / n;
  return (Mat3::Identity() - u * u.transpose()) / n;
}

using Row3 = Eigen::Matrix<double, 1, 3>;

}  // namespace

void needle_objective_inputs(const Positions& needle_nodes, const Vec3& target, const Vec3& target_tangent,
                             const Vec3& entry_point, ObjectiveInputs& in) {
  const Index nodes = needle_nodes.rows();
  ISONEEDLE_ASSERT(nodes >= 2 && needle_nodes.cols() == 3, "needle_objective_inputs: a needle of at least 2 nodes, #N by 3");
  in.needle_nodes = needle_nodes;
  in.tip = needle_nodes.row(nodes - 1).transpose();
  in.tip_previous = needle_nodes.row(nodes - 2).transpose();
  in.base = needle_nodes.row(0).transpose();
  in.base_next = needle_nodes.row(1).transpose();
  in.target = target;
  in.target_tangent = target_tangent;
  in.entry_point = entry_point;
  in.entry_tissue_point.reset();
}

Index objective_count(const ObjectiveSet& set) {
  return (set.position ? 3 : 0) + (set.tip_angle ? angle_size(set) : 0) + (set.base_angle ? angle_size(set) : 0) +
         (set.rcm ? 3 : 0);
}

std::vector<std::string> objective_names(const ObjectiveSet& set) {
  std::vector<std::string> names;
  if (set.position) names.insert(names.end(), {"e_x", "e_y", "e_z"});
  if (set.tip_angle) {
    if (set.signed_angles) names.insert(names.end(), {"theta_1_u", "theta_1_v"});
    else names.emplace_back("theta_1");
  }
  if (set.base_angle) {
    if (set.signed_angles) names.insert(names.end(), {"theta_2_u", "theta_2_v"});
    else names.emplace_back("theta_2");
  }
  if (set.rcm) names.insert(names.end(), {"e_rcm_x", "e_rcm_y", "e_rcm_z"});
  return names;
}

double angle_between(const Vec3& a, const Vec3& b) { return std::atan2(a.cross(b).norm(), a.dot(b)); }

Vec3 rcm_point(const ObjectiveInputs& in, const ObjectiveSet& set) {
  if (!set.rcm_follows_tissue) return in.entry_point;
  if (!in.entry_tissue_point)
    throw InputError("ObjectiveInputs.entry_tissue_point", "required when ObjectiveSet.rcm_follows_tissue is set");
  return *in.entry_tissue_point;
}

PolylinePoint rcm_projection(const ObjectiveInputs& in, const ObjectiveSet& set) {
  if (in.needle_nodes.rows() < 2)
    throw InputError("ObjectiveInputs.needle_nodes", "at least 2 nodes are needed for the RCM projection");
  return closest_point_on_polyline(in.needle_nodes, rcm_point(in, set));
}

std::pair<Vec3, Vec3> angle_axes(const Vec3& reference, const Vec3& tangent) {
  Index k = 0;
  tangent.cwiseAbs().minCoeff(&k);
  const Vec3 h = Vec3::Unit(k);
  const Vec3 u = h - h.dot(reference) * reference;
  const double n = u.norm();
  if (!(n > 1e-6))
    throw NumericalError("angle_axes: reference direction parallel to the helper axis; signed angles undefined");
  const Vec3 uu = u / n;
  return {uu, reference.cross(uu)};
}

VectorX evaluate_objectives(const ObjectiveInputs& in, const ObjectiveSet& set) {
  VectorX e;
  evaluate_objectives(in, set, e);
  return e;
}

void evaluate_objectives(const ObjectiveInputs& in, const ObjectiveSet& set, VectorX& e) {
  validate(in, set);
  e.resize(objective_count(set));
  Index row = 0;
  if (set.position) {
    e.segment<3>(row) = in.target - in.tip;
    row += 3;
  }
  const Vec3 o = set.tip_angle || set.signed_angles ? unit_direction(in.target_tangent, "target_tangent") : Vec3::UnitZ();
  if (set.tip_angle) {
    const Vec3 t = unit_direction(in.tip - in.tip_previous, "tip_previous");
    if (set.signed_angles) {
      e.segment<2>(row) = signed_angle(o, t, o);
      row += 2;
    } else {
      e[row++] = angle_between(o, t);
    }
  }
  if (set.base_angle) {
    const Vec3 p = rcm_point(in, set);
    const Vec3 ev = unit_direction(p - in.base, "entry_point");
    const Vec3 n = unit_direction(in.base_next - in.base, "base_next");
    if (set.signed_angles) {
      e.segment<2>(row) = signed_angle(ev, n, o);
      row += 2;
    } else {
      e[row++] = angle_between(ev, n);
    }
  }
  if (set.rcm) {
    const Vec3 p = rcm_point(in, set);
    e.segment<3>(row) = p - closest_point_on_polyline(in.needle_nodes, p).point;
    row += 3;
  }
  ISONEEDLE_ASSERT(row == e.size(), "objective row count");
}

VectorX objective_positions(const ObjectiveInputs& in, const ObjectiveSet& set, Index segment) {
  VectorX y = VectorX::Zero(objective_position_size);
  y.segment<3>(block_offset(ObjectiveBlock::tip)) = in.tip;
  y.segment<3>(block_offset(ObjectiveBlock::tip_previous)) = in.tip_previous;
  y.segment<3>(block_offset(ObjectiveBlock::base)) = in.base;
  y.segment<3>(block_offset(ObjectiveBlock::base_next)) = in.base_next;
  if (set.rcm && in.needle_nodes.rows() >= 2) {
    ISONEEDLE_ASSERT(segment >= 0 && segment + 1 < in.needle_nodes.rows(), "RCM segment out of range");
    y.segment<3>(block_offset(ObjectiveBlock::rcm_a)) = in.needle_nodes.row(segment).transpose();
    y.segment<3>(block_offset(ObjectiveBlock::rcm_b)) = in.needle_nodes.row(segment + 1).transpose();
  }
  y.segment<3>(block_offset(ObjectiveBlock::target)) = in.target;
  if (!set.rcm_follows_tissue) y.segment<3>(block_offset(ObjectiveBlock::rcm_point)) = in.entry_point;
  else if (in.entry_tissue_point) y.segment<3>(block_offset(ObjectiveBlock::rcm_point)) = *in.entry_tissue_point;
  y.segment<3>(block_offset(ObjectiveBlock::target_tangent)) = in.target_tangent;
  return y;
}

MatrixX linearized_objective_jacobian(const ObjectiveInputs& in, const ObjectiveSet& set, RcmLinearization rcm) {
  validate(in, set);
  MatrixX J = MatrixX::Zero(objective_count(set), objective_position_size);
  const Index tip = block_offset(ObjectiveBlock::tip), tip_prev = block_offset(ObjectiveBlock::tip_previous);
  const Index base = block_offset(ObjectiveBlock::base), base_next = block_offset(ObjectiveBlock::base_next);
  const Index ra = block_offset(ObjectiveBlock::rcm_a), rb = block_offset(ObjectiveBlock::rcm_b);
  const Index target = block_offset(ObjectiveBlock::target), rp = block_offset(ObjectiveBlock::rcm_point);
  const Index tangent = block_offset(ObjectiveBlock::target_tangent);
  Index row = 0;
  if (set.position) {
    J.block<3, 3>(row, tip) = -Mat3::Identity();
    J.block<3, 3>(row, target) = Mat3::Identity();
    row += 3;
  }
  const Vec3 o = set.tip_angle || set.signed_angles ? unit_direction(in.target_tangent, "target_tangent") : Vec3::UnitZ();
  if (set.tip_angle) {
    const Vec3 d = in.tip - in.tip_previous;
    if (set.signed_angles) {
      // Central differences of the smooth signed components w.r.t. d and w.r.t. the raw tangent
      // (reference and axes both follow o; the discrete helper axis is held at this o's).
      const Vec3 t = d.normalized(), raw_o = in.target_tangent;
      const double step = 1e-7 * d.norm(), step_o = 1e-7 * raw_o.norm();
      Eigen::Matrix<double, 2, 3> G;
      for (int k = 0; k < 3; ++k) {
        const Vec3 dk = step * Vec3::Unit(k);
        G.col(k) = (signed_angle(o, (d + dk).normalized(), o) - signed_angle(o, (d - dk).normalized(), o)) / (2 * step);
        const Vec3 op = (raw_o + step_o * Vec3::Unit(k)).normalized(), om = (raw_o - step_o * Vec3::Unit(k)).normalized();
        J.block<2, 1>(row, tangent + k) = (signed_angle(op, t, o) - signed_angle(om, t, o)) / (2 * step_o);
      }
      J.block<2, 3>(row, tip) = G;
      J.block<2, 3>(row, tip_prev) = -G;
      row += 2;
    } else {
      Vec3 ga, gb;
      angle_gradients(o, d.normalized(), &ga, &gb);
      const Row3 g = gb.transpose() * normalize_jacobian(d);
      J.block<1, 3>(row, tip) = g;
      J.block<1, 3>(row, tip_prev) = -g;
      J.block<1, 3>(row, tangent) = ga.transpose() * normalize_jacobian(in.target_tangent);
      row += 1;
    }
  }
  if (set.base_angle) {
    const Vec3 p = rcm_point(in, set);
    const Vec3 de = p - in.base, dn = in.base_next - in.base;
    if (set.signed_angles) {
      // Variables (p, base, base_next); reference e = normalize(p − base), measured n.
      auto f = [&](const Vec3& pp, const Vec3& bb, const Vec3& bn) {
        return signed_angle((pp - bb).normalized(), (bn - bb).normalized(), o);
      };
      const double step = 1e-7 * std::min(de.norm(), dn.norm());
      for (int k = 0; k < 3; ++k) {
        const Vec3 dk = step * Vec3::Unit(k);
        J.block<2, 1>(row, rp + k) = (f(p + dk, in.base, in.base_next) - f(p - dk, in.base, in.base_next)) / (2 * step);
        J.block<2, 1>(row, base + k) = (f(p, in.base + dk, in.base_next) - f(p, in.base - dk, in.base_next)) / (2 * step);
        J.block<2, 1>(row, base_next + k) =
            (f(p, in.base, in.base_next + dk) - f(p, in.base, in.base_next - dk)) / (2 * step);
      }
      row += 2;
    } else {
      Vec3 ga, gb;
      angle_gradients(de.normalized(), dn.normalized(), &ga, &gb);
      const Row3 g_e = ga.transpose() * normalize_jacobian(de);  // w.r.t. (p − base)
      const Row3 g_n = gb.transpose() * normalize_jacobian(dn);  // w.r.t. (base_next − base)
      J.block<1, 3>(row, rp) = g_e;
      J.block<1, 3>(row, base_next) = g_n;
      J.block<1, 3>(row, base) = -g_e - g_n;
      row += 1;
    }
  }
  if (set.rcm) {
    const Vec3 p = rcm_point(in, set);
    const PolylinePoint proj = closest_point_on_polyline(in.needle_nodes, p);
    const Vec3 a = in.needle_nodes.row(proj.segment).transpose();
    const Vec3 b = in.needle_nodes.row(proj.segment + 1).transpose();
    const double L = (b - a).norm();
    const double s = proj.s;
    J.block<3, 3>(row, rp) = Mat3::Identity();
    if (rcm == RcmLinearization::fixed_parameter) {
      J.block<3, 3>(row, ra) = -(1.0 - s) * Mat3::Identity();
      J.block<3, 3>(row, rb) = -s * Mat3::Identity();
    } else if (!(L > 0.0) || s <= 0.0) {
      J.block<3, 3>(row, ra) = -Mat3::Identity();  // closest point is node a
    } else if (s >= 1.0) {
      J.block<3, 3>(row, rb) = -Mat3::Identity();  // closest point is node b
    } else {
      // e = P (p − a), P = I − ℓℓᵀ: ∂e/∂p = P, ∂e/∂b = −s P − ℓ eᵀ/L, ∂e/∂a = −(1 − s) P + ℓ eᵀ/L.
      const Vec3 l = (b - a) / L;
      const Mat3 P = Mat3::Identity() - l * l.transpose();
      const Vec3 e = P * (p - a);
      const Mat3 slide = l * e.transpose() / L;
      J.block<3, 3>(row, rp) = P;
      J.block<3, 3>(row, ra) = -(1.0 - s) * P + slide;
      J.block<3, 3>(row, rb) = -s * P - slide;
    }
    row += 3;
  }
  ISONEEDLE_ASSERT(row == J.rows(), "objective row count");
  return J;
}

VectorX evaluate_linearized(const ObjectiveInputs& at, const ObjectiveInputs& moved, const ObjectiveSet& set,
                            RcmLinearization rcm) {
  Index segment = 0;
  if (set.rcm) {
    segment = rcm_projection(at, set).segment;
    if (moved.needle_nodes.rows() != at.needle_nodes.rows())
      throw InputError("ObjectiveInputs.needle_nodes", "moved and current needle must have the same number of nodes");
  }
  const VectorX dy = objective_positions(moved, set, segment) - objective_positions(at, set, segment);
  return evaluate_objectives(at, set) + linearized_objective_jacobian(at, set, rcm) * dy;
}

std::vector<ObjectiveGroup> objective_groups(const ObjectiveSet& set) {
  std::vector<ObjectiveGroup> groups;
  const int angle_rows = set.signed_angles ? 2 : 1;
  if (set.position) groups.insert(groups.end(), 3, ObjectiveGroup::position);
  if (set.tip_angle) groups.insert(groups.end(), angle_rows, ObjectiveGroup::tip_angle);
  if (set.base_angle) groups.insert(groups.end(), angle_rows, ObjectiveGroup::base_angle);
  if (set.rcm) groups.insert(groups.end(), 3, ObjectiveGroup::rcm);
  return groups;
}

VirtualObjectiveRows virtual_objective_rows(const ObjectiveInputs& at, const ObjectiveSet& set, Index dofs_per_node) {
  ISONEEDLE_ASSERT(dofs_per_node >= 3, "virtual_objective_rows: at least 3 DOFs per node");
  const Index nodes = at.needle_nodes.rows();
  if (nodes < 2) throw InputError("ObjectiveInputs.needle_nodes", "expected at least 2 needle nodes, got " + std::to_string(nodes));
  VirtualObjectiveRows rows;
  rows.value = evaluate_objectives(at, set);
  const MatrixX J = linearized_objective_jacobian(at, set, RcmLinearization::fixed_parameter);
  const Index segment = set.rcm ? rcm_projection(at, set).segment : 0;
  // Needle node of each position block (−1: not a needle node).
  // The tangent block has no DOF: a row over positions cannot carry the path's turn (see the header).
  const Index node_of[objective_block_count] = {nodes - 1, nodes - 2, 0, 1, set.rcm ? segment : -1, set.rcm ? segment + 1 : -1, -1, -1, -1};
  Triplets t;
  for (Index b = 0; b < objective_block_count; ++b) {
    if (node_of[b] < 0) continue;
    for (Index r = 0; r < J.rows(); ++r)
      for (int k = 0; k < 3; ++k)
        if (const double v = J(r, 3 * b + k); v != 0.0)
          t.emplace_back(static_cast<int>(r), static_cast<int>(dofs_per_node * node_of[b] + k), v);
  }
  rows.needle.resize(J.rows(), dofs_per_node * nodes);
  rows.needle.setFromTriplets(t.begin(), t.end());  // duplicates (one node, two blocks) are summed
  rows.target = J.middleCols<3>(block_offset(ObjectiveBlock::target));
  rows.rcm_point = J.middleCols<3>(block_offset(ObjectiveBlock::rcm_point));
  return rows;
}

}  // namespace isoneedle
