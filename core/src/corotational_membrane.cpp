// Corotational constant-strain triangle membrane. Derivations: docs/mechanics/membrane.md.
#include "isoneedle/core/corotational_membrane.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {

namespace {

using Mat2 = Eigen::Matrix2d;
using Vec2 = Eigen::Vector2d;

// Smallest norm treated as a direction; below it a vector is considered exactly zero.
constexpr double kTinyNorm = 1e-300;

std::string describe(double v) {
  std::ostringstream os;
  os.precision(17);
  os << v;
  return os.str();
}

// A unit vector orthogonal to the unit vector `q`: cross with the axis least aligned with q.
Vec3 any_perpendicular(const Vec3& q) {
  Index axis = 0;
  q.cwiseAbs().minCoeff(&axis);
  Vec3 e = Vec3::Zero();
  e[axis] = 1.0;
  return q.cross(e).normalized();
}

// σ (tensor) from Voigt [σ₀₀, σ₁₁, σ₀₁].
Mat2 voigt_to_tensor(const Eigen::Vector3d& v) {
  Mat2 t;
  t << v[0], v[2], v[2], v[1];
  return t;
}

// Voigt form of a (symmetric) 2×2 strain-like matrix with engineering shear: (M₀₀, M₁₁, M₀₁+M₁₀).
Eigen::Vector3d engineering_voigt(const Mat2& M) { return {M(0, 0), M(1, 1), M(0, 1) + M(1, 0)}; }

// Small strain of the symmetric stretch S: ε = (S₀₀−1, S₁₁−1, 2S₀₁).
Eigen::Vector3d small_strain(const Mat2& S) { return engineering_voigt(S - Mat2::Identity()); }

}  // namespace

void validate(const MembraneMaterial& material, const std::string& where) {
  const auto require = [&](bool ok, const char* field, double value, const char* expected) {
    if (!ok) throw InputError(where, std::string(field) + " must be " + expected + " (got " + describe(value) + ")");
  };
  const MembraneMaterial& m = material;
  require(std::isfinite(m.young_modulus) && m.young_modulus > 0.0, "young_modulus", m.young_modulus,
          "finite and > 0 Pa");
  require(std::isfinite(m.poisson_ratio) && m.poisson_ratio > -1.0 && m.poisson_ratio < 0.5, "poisson_ratio",
          m.poisson_ratio, "finite and in (-1, 0.5)");
  require(std::isfinite(m.thickness) && m.thickness > 0.0, "thickness", m.thickness, "finite and > 0 m");
  require(std::isfinite(m.density) && m.density > 0.0, "density", m.density, "finite and > 0 kg/m^3");
}

void membrane_polar_decomposition(const Mat32& F, Mat32& R, Mat2& S) {
  // Gram–Schmidt F = Q T with T upper triangular, T₀₀ = |f₀| ≥ 0, T₁₁ = |f₁ − (q₀·f₁)q₀| ≥ 0.
  const Vec3 f0 = F.col(0);
  const Vec3 f1 = F.col(1);
  Mat32 Q;
  const double n0 = f0.norm();
  if (n0 > kTinyNorm) {
    Q.col(0) = f0 / n0;
  } else {
    const double n1 = f1.norm();
    Q.col(0) = n1 > kTinyNorm ? Vec3(f1 / n1) : Vec3::UnitX();
  }
  Vec3 r = f1 - Q.col(0).dot(f1) * Q.col(0);
  r -= Q.col(0).dot(r) * Q.col(0);  // second pass ("twice is enough"): orthogonal to rounding
  const double nr = r.norm();
  Q.col(1) = nr > kTinyNorm ? Vec3(r / nr) : any_perpendicular(Q.col(0));
  const Mat2 T = Q.transpose() * F;
  // 2×2 polar factor of T = R(θ) S: Rᵀ(θ)T symmetric ⇔ tan θ = (T₁₀ − T₀₁)/(T₀₀ + T₁₁); the
  // denominator is ≥ 0 by construction, so the branch is the one with S positive semi-definite.
  const double a = T(0, 0) + T(1, 1);
  const double b = T(1, 0) - T(0, 1);
  const double h = std::hypot(a, b);
  const double c = h > 0.0 ? a / h : 1.0;
  const double s = h > 0.0 ? b / h : 0.0;
  Mat2 rot;
  rot << c, -s, s, c;
  R = Q * rot;
  S = rot.transpose() * T;
  S(0, 1) = S(1, 0) = 0.5 * (S(0, 1) + S(1, 0));
}

CorotationalMembrane::CorotationalMembrane(const Positions& rest_positions, const Triangles& triangles,
                                           const MembraneMaterial& material, MembraneTangent tangent)
    : m_rest(rest_positions), m_triangles(triangles), m_material(material), m_tangent(tangent) {
  validate(material);
  for (Index i = 0; i < m_rest.rows(); ++i) {
    if (!m_rest.row(i).allFinite()) throw InputError("node " + std::to_string(i), "rest position is not finite");
  }
  const double E = material.young_modulus;
  const double nu = material.poisson_ratio;
  const double t = material.thickness;
  m_elasticity << 1.0, nu, 0.0, nu, 1.0, 0.0, 0.0, 0.0, 0.5 * (1.0 - nu);
  m_elasticity *= E / (1.0 - nu * nu);

  const auto count = static_cast<std::size_t>(m_triangles.rows());
  m_frame.resize(count);
  m_shape_gradients.resize(count);
  m_area.resize(count);
  m_stiffness.resize(count);
  const Index nodes = m_rest.rows();
  for (Index f = 0; f < m_triangles.rows(); ++f) {
    const std::string where = "triangle " + std::to_string(f);
    for (int a = 0; a < 3; ++a) {
      const int v = m_triangles(f, a);
      if (v < 0 || v >= nodes) {
        throw InputError(where, "node index " + std::to_string(v) + " out of range [0, " + std::to_string(nodes) + ")");
      }
    }
    const Vec3 X0 = m_rest.row(m_triangles(f, 0)).transpose();
    const Vec3 e01 = m_rest.row(m_triangles(f, 1)).transpose() - X0;
    const Vec3 e02 = m_rest.row(m_triangles(f, 2)).transpose() - X0;
    const Vec3 e12 = e02 - e01;
    const double longest_sq = std::max({e01.squaredNorm(), e02.squaredNorm(), e12.squaredNorm()});
    const Vec3 normal = e01.cross(e02);
    const double twice_area = normal.norm();
    if (!(longest_sq > 0.0) || !(twice_area > 1e-12 * longest_sq)) {
      throw InputError(where, "degenerate rest triangle (area " + describe(0.5 * twice_area) +
                                  " m^2, longest edge " + describe(std::sqrt(longest_sq)) + " m)");
    }
    // Rest 2-D frame: e₁ along edge 01, e₂ = n × e₁ in the plane.
    const Vec3 e1 = e01.normalized();
    const Vec3 e2 = (normal / twice_area).cross(e1);
    Mat32& P = m_frame[static_cast<std::size_t>(f)];
    P.col(0) = e1;
    P.col(1) = e2;
    Mat2 Dm;
    Dm << e01.norm(), e02.dot(e1), 0.0, e02.dot(e2);
    const Mat2 Dm_inv = Dm.inverse();
    // F = D_s D_m⁻¹ = Σ_a x_a ∇N_aᵀ: rows of G are ∇N₀ = −(∇N₁+∇N₂), ∇N₁, ∇N₂.
    Eigen::Matrix<double, 3, 2> G;
    G.row(1) = Dm_inv.row(0);
    G.row(2) = Dm_inv.row(1);
    G.row(0) = -(G.row(1) + G.row(2));
    m_shape_gradients[static_cast<std::size_t>(f)] = G;
    const double area = 0.5 * Dm.determinant();
    m_area[static_cast<std::size_t>(f)] = area;
    // Linear CST stiffness K₀ = t A Bᵀ C B (Felippa ch. 15).
    Eigen::Matrix<double, 3, 6> B = Eigen::Matrix<double, 3, 6>::Zero();
    for (int a = 0; a < 3; ++a) {
      B(0, 2 * a) = G(a, 0);
      B(1, 2 * a + 1) = G(a, 1);
      B(2, 2 * a) = G(a, 1);
      B(2, 2 * a + 1) = G(a, 0);
    }
    m_stiffness[static_cast<std::size_t>(f)] = t * area * B.transpose() * m_elasticity * B;
  }
}

void CorotationalMembrane::check_state(const ObjectState& state) const {
  ISONEEDLE_ASSERT(state.orientations.empty(), "CorotationalMembrane: state must have 3 DOFs per node");
  ISONEEDLE_ASSERT(state.positions.rows() == m_rest.rows(), "CorotationalMembrane: state node count mismatch");
}

void CorotationalMembrane::element_kinematics(const ObjectState& state, Index f, Mat32& R, Mat2& S,
                                              Eigen::Vector3d& strain) const {
  const auto& G = m_shape_gradients[static_cast<std::size_t>(f)];
  Mat32 F = Mat32::Zero();
  for (int a = 0; a < 3; ++a) {
    F.noalias() += state.positions.row(m_triangles(f, a)).transpose() * G.row(a);
  }
  membrane_polar_decomposition(F, R, S);
  strain = small_strain(S);
}

double CorotationalMembrane::potential_energy(const ObjectState& state) const {
  check_state(state);
  const double t = m_material.thickness;
  double energy = 0.0;
  Mat32 R;
  Mat2 S;
  Eigen::Vector3d eps;
  for (Index f = 0; f < m_triangles.rows(); ++f) {
    element_kinematics(state, f, R, S, eps);
    energy += 0.5 * t * m_area[static_cast<std::size_t>(f)] * eps.dot(m_elasticity * eps);
  }
  return energy;
}

void CorotationalMembrane::add_force(const ObjectState& state, Eigen::Ref<VectorX> force) const {
  check_state(state);
  ISONEEDLE_ASSERT(force.size() == 3 * m_rest.rows(), "CorotationalMembrane::add_force: wrong force size");
  Mat32 R;
  Mat2 S;
  Eigen::Vector3d eps;
  for (Index f = 0; f < m_triangles.rows(); ++f) {
    element_kinematics(state, f, R, S, eps);
    add_element_force(f, R, eps, force);
  }
}

void CorotationalMembrane::add_force_and_stiffness(const ObjectState& state, double scale, Eigen::Ref<VectorX> force,
                                                   Triplets& K) const {
  check_state(state);
  ISONEEDLE_ASSERT(force.size() == 3 * m_rest.rows(), "CorotationalMembrane::add_force_and_stiffness: wrong force size");
  Mat32 R;
  Mat2 S;
  Eigen::Vector3d eps;
  for (Index f = 0; f < m_triangles.rows(); ++f) {
    element_kinematics(state, f, R, S, eps);  // one polar decomposition for both
    add_element_force(f, R, eps, force);
    append_element_tangent(f, element_tangent(f, R, S, eps, m_tangent), scale, K);
  }
}

void CorotationalMembrane::add_element_force(Index f, const Mat32& R, const Eigen::Vector3d& eps,
                                             Eigen::Ref<VectorX> force) const {
  const auto& G = m_shape_gradients[static_cast<std::size_t>(f)];
  // First Piola stress (per unit rest area and thickness): P = R σ; f_a = −t A P ∇N_a.
  const Mat32 P = R * voigt_to_tensor(m_elasticity * eps);
  const double tA = m_material.thickness * m_area[static_cast<std::size_t>(f)];
  for (int a = 0; a < 3; ++a) {
    force.segment<3>(3 * m_triangles(f, a)).noalias() -= tA * P * G.row(a).transpose();
  }
}

CorotationalMembrane::Mat9 CorotationalMembrane::element_tangent(const ObjectState& state, Index f,
                                                                 MembraneTangent tangent) const {
  check_state(state);
  ISONEEDLE_ASSERT(f >= 0 && f < m_triangles.rows(), "CorotationalMembrane::element_tangent: triangle index");
  Mat32 R;
  Mat2 S;
  Eigen::Vector3d eps;
  element_kinematics(state, f, R, S, eps);
  return element_tangent(f, R, S, eps, tangent);
}

CorotationalMembrane::Mat9 CorotationalMembrane::element_tangent(Index f, const Mat32& R, const Mat2& S,
                                                                 const Eigen::Vector3d& eps,
                                                                 MembraneTangent tangent) const {
  const auto fi = static_cast<std::size_t>(f);
  Mat9 K;
  if (tangent == MembraneTangent::corotational) {
    const Mat6& K0 = m_stiffness[fi];
    for (int a = 0; a < 3; ++a) {
      for (int b = 0; b < 3; ++b) {
        K.block<3, 3>(3 * a, 3 * b).noalias() = R * K0.block<2, 2>(2 * a, 2 * b) * R.transpose();
      }
    }
    return K;
  }
  // Exact Hessian: K_(a,i),(b,k) = t A (dP ∇N_a)_i for dF = e_k ∇N_bᵀ, with
  // dP = dR σ + R dσ, Rᵀ dF = ω J S + dS (ω = ((RᵀdF)₁₀ − (RᵀdF)₀₁)/tr S),
  // dR = ω R J + n (nᵀ dF) S⁻¹  (docs/mechanics/membrane.md).
  const auto& G = m_shape_gradients[fi];
  const double tA = m_material.thickness * m_area[fi];
  const Mat2 sigma = voigt_to_tensor(m_elasticity * eps);
  const Vec3 n = R.col(0).cross(R.col(1));
  Mat2 J;
  J << 0.0, -1.0, 1.0, 0.0;
  const double trace = S.trace();
  const double det = S.determinant();
  // The tilt term needs S⁻¹: dropped for a (nearly) collapsed triangle, where E is not smooth.
  const bool invertible = det > 1e-14 * trace * trace && trace > 0.0;
  const Mat2 S_inv_sigma = invertible ? Mat2(S.inverse() * sigma) : Mat2::Zero();
  const Mat32 RJ = R * J;
  for (int b = 0; b < 3; ++b) {
    for (int k = 0; k < 3; ++k) {
      const Eigen::RowVector2d g = G.row(b);
      const Mat2 RtdF = R.row(k).transpose() * g;  // Rᵀ (e_k gᵀ)
      const double omega = trace > 0.0 ? (RtdF(1, 0) - RtdF(0, 1)) / trace : 0.0;
      Mat2 dS = RtdF - omega * J * S;
      dS(0, 1) = dS(1, 0) = 0.5 * (dS(0, 1) + dS(1, 0));
      const Mat2 dsigma = voigt_to_tensor(m_elasticity * engineering_voigt(dS));
      Mat32 dP = omega * RJ * sigma + R * dsigma;
      dP.noalias() += n * (n[k] * g) * S_inv_sigma;
      for (int a = 0; a < 3; ++a) {
        K.block<3, 1>(3 * a, 3 * b + k).noalias() = tA * dP * G.row(a).transpose();
      }
    }
  }
  // Symmetric in exact arithmetic (a Hessian); remove rounding asymmetry.
  const Mat9 Kt = K.transpose();
  K = 0.5 * (K + Kt);
  return K;
}

void CorotationalMembrane::add_stiffness(const ObjectState& state, double scale, Triplets& K) const {
  check_state(state);
  for (Index f = 0; f < m_triangles.rows(); ++f) append_element_tangent(f, element_tangent(state, f, m_tangent), scale, K);
}

void CorotationalMembrane::append_element_tangent(Index f, const Mat9& Ke, double scale, Triplets& K) const {
  for (int a = 0; a < 3; ++a) {
    for (int b = 0; b < 3; ++b) {
      const int row0 = 3 * m_triangles(f, a);
      const int col0 = 3 * m_triangles(f, b);
      for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) K.emplace_back(row0 + i, col0 + j, scale * Ke(3 * a + i, 3 * b + j));
      }
    }
  }
}

void CorotationalMembrane::add_lumped_mass(Eigen::Ref<VectorX> m) const {
  ISONEEDLE_ASSERT(m.size() == 3 * m_rest.rows(), "CorotationalMembrane::add_lumped_mass: wrong mass size");
  const double rho_t = m_material.density * m_material.thickness;
  for (Index f = 0; f < m_triangles.rows(); ++f) {
    const double share = rho_t * m_area[static_cast<std::size_t>(f)] / 3.0;
    for (int a = 0; a < 3; ++a) m.segment<3>(3 * m_triangles(f, a)).array() += share;
  }
}

std::vector<Mat32> CorotationalMembrane::element_rotations(const ObjectState& state) const {
  check_state(state);
  std::vector<Mat32> rotations(static_cast<std::size_t>(m_triangles.rows()));
  Mat2 S;
  Eigen::Vector3d eps;
  for (Index f = 0; f < m_triangles.rows(); ++f) element_kinematics(state, f, rotations[static_cast<std::size_t>(f)], S, eps);
  return rotations;
}

Eigen::Matrix2d CorotationalMembrane::element_stress(const ObjectState& state, Index f) const {
  check_state(state);
  ISONEEDLE_ASSERT(f >= 0 && f < m_triangles.rows(), "CorotationalMembrane::element_stress: triangle index");
  Mat32 R;
  Mat2 S;
  Eigen::Vector3d eps;
  element_kinematics(state, f, R, S, eps);
  return voigt_to_tensor(m_elasticity * eps);
}

VectorX CorotationalMembrane::element_von_mises(const ObjectState& state) const {
  VectorX vm(m_triangles.rows());
  for (Index f = 0; f < m_triangles.rows(); ++f) {
    const Mat2 s = element_stress(state, f);
    vm[f] = std::sqrt(std::max(0.0, s(0, 0) * s(0, 0) - s(0, 0) * s(1, 1) + s(1, 1) * s(1, 1) + 3.0 * s(0, 1) * s(0, 1)));
  }
  return vm;
}

}  // namespace isoneedle
