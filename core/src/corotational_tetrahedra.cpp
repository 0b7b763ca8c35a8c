#include "isoneedle/core/corotational_tetrahedra.hpp"

#include <Eigen/LU>
#include <algorithm>
#include <cstring>
#include <Eigen/SVD>
#include <cmath>
#include <string>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {
namespace {

using Vec12 = Eigen::Matrix<double, 12, 1>;
using Mat12 = CorotationalTetrahedra::Mat12;
using Mat6 = Eigen::Matrix<double, 6, 6>;
using Mat6x12 = Eigen::Matrix<double, 6, 12>;

std::string element_where(Index e) { return "element " + std::to_string(e); }

/// Isotropic Hooke matrix in Voigt order (xx, yy, zz, yz, zx, xy) with engineering shear strains.
Mat6 hooke_matrix(const TetrahedronMaterial& m) {
  const double E = m.young_modulus;
  const double nu = m.poisson_ratio;
  const double lambda = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu));
  const double mu = E / (2.0 * (1.0 + nu));
  Mat6 C = Mat6::Zero();
  C.topLeftCorner<3, 3>().setConstant(lambda);
  C.topLeftCorner<3, 3>().diagonal().array() += 2.0 * mu;
  C.bottomRightCorner<3, 3>().diagonal().setConstant(mu);
  return C;
}

/// Gradient of the shape function of local node a (1/m): row a−1 of D_m⁻¹ for a ≥ 1, minus their sum for a = 0.
Vec3 shape_gradient(const Mat3& Dm_inv, int a) {
  if (a == 0) return -Dm_inv.colwise().sum().transpose();
  return Dm_inv.row(a - 1).transpose();
}

/// Voigt stress of a Voigt strain vector → symmetric 3×3 tensor.
Mat3 voigt_to_tensor(const Eigen::Matrix<double, 6, 1>& s) {
  Mat3 t;
  t << s(0), s(5), s(4),  //
      s(5), s(1), s(3),   //
      s(4), s(3), s(2);
  return t;
}

}  // namespace

void validate(const TetrahedronMaterial& m, const std::string& where) {
  if (!std::isfinite(m.young_modulus) || !(m.young_modulus > 0.0))
    throw InputError(where, "young_modulus must be finite and > 0 Pa, got " + std::to_string(m.young_modulus));
  if (!std::isfinite(m.poisson_ratio) || !(m.poisson_ratio > -1.0) || !(m.poisson_ratio < 0.5))
    throw InputError(where, "poisson_ratio must be finite with -1 < nu < 0.5, got " + std::to_string(m.poisson_ratio));
  if (!std::isfinite(m.density) || !(m.density > 0.0))
    throw InputError(where, "density must be finite and > 0 kg/m^3, got " + std::to_string(m.density));
}

double von_mises_stress(const Mat3& s) {
  const double dxy = s(0, 0) - s(1, 1);
  const double dyz = s(1, 1) - s(2, 2);
  const double dzx = s(2, 2) - s(0, 0);
  const double shear = s(0, 1) * s(0, 1) + s(1, 2) * s(1, 2) + s(2, 0) * s(2, 0);
  return std::sqrt(0.5 * (dxy * dxy + dyz * dyz + dzx * dzx) + 3.0 * shear);
}

namespace {

/// R = U Vᵀ from the SVD F = U Σ Vᵀ, made proper when det F < 0.
Mat3 svd_polar_rotation(const Mat3& F) {
  const Eigen::JacobiSVD<Mat3> svd(F, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Mat3 U = svd.matrixU();
  const Mat3& V = svd.matrixV();
  // Singular values are sorted decreasingly: flipping the last column of U turns an improper
  // U Vᵀ into the closest proper rotation (the smallest stretch becomes the negative one).
  if ((U * V.transpose()).determinant() < 0.0) U.col(2) = -U.col(2);
  return U * V.transpose();
}

/// The polar rotation of F with det F > 0 by Newton's iteration X ← ½(γX + γ⁻¹X⁻ᵀ), X₀ = F, with
/// Frobenius-norm scaling γ = (‖X⁻¹‖/‖X‖)^½ (Higham 1986, "Computing the polar decomposition —
/// with applications"); X⁻ᵀ from the cofactors. Converges quadratically to U Vᵀ; stops when a step
/// changes X by ≤ 1e-9 (the next error is then ~1e-18). False (R untouched) when det F ≤ 0 or
/// without convergence in 20 steps: the caller then uses the SVD.
bool newton_polar_rotation(const Mat3& F, Mat3& R) {
  Mat3 X = F;
  for (int it = 0; it < 20; ++it) {
    Mat3 cofactor;
    cofactor.col(0) = X.col(1).cross(X.col(2));
    cofactor.col(1) = X.col(2).cross(X.col(0));
    cofactor.col(2) = X.col(0).cross(X.col(1));
    const double det = X.col(0).dot(cofactor.col(0));
    if (!(det > 0.0)) return false;
    const Mat3 inverse_transpose = cofactor / det;
    const double gamma = std::sqrt(std::sqrt(inverse_transpose.squaredNorm() / X.squaredNorm()));
    const Mat3 next = 0.5 * (gamma * X + inverse_transpose / gamma);
    const double change = (next - X).squaredNorm();
    X = next;
    if (change <= 1e-18) {
      R = X;
      return true;
    }
  }
  return false;
}

}  // namespace

Mat3 polar_rotation(const Mat3& F, Mat3* S) {
  Mat3 R;
  if (!newton_polar_rotation(F, R)) R = svd_polar_rotation(F);
  if (S != nullptr) *S = R.transpose() * F;
  return R;
}

CorotationalTetrahedra::CorotationalTetrahedra(const Positions& rest_positions, const Tetrahedra& tetrahedra,
                                               const TetrahedronMaterial& material, TetrahedronTangent tangent)
    : m_rest(rest_positions), m_tets(tetrahedra), m_material(material), m_tangent(tangent) {
  validate(material);
  for (Index i = 0; i < m_rest.rows(); ++i)
    if (!m_rest.row(i).allFinite()) throw InputError("node " + std::to_string(i), "rest position is not finite");

  m_hooke = hooke_matrix(material);
  const Mat6& C = m_hooke;
  const auto n = static_cast<std::size_t>(m_tets.rows());
  m_rest_shape_inverse.resize(n);
  m_volume.resize(n);
  m_stiffness.resize(n);
  m_strain_displacement.resize(n);
  const Index nv = m_rest.rows();
  for (Index e = 0; e < m_tets.rows(); ++e) {
    for (int a = 0; a < 4; ++a) {
      const int v = m_tets(e, a);
      if (v < 0 || v >= nv)
        throw InputError(element_where(e), "node index " + std::to_string(v) + " (local " + std::to_string(a) +
                                               ") out of range [0, " + std::to_string(nv) + ")");
    }
    Mat3 Dm;
    double longest = 0.0;
    for (int a = 1; a < 4; ++a) Dm.col(a - 1) = (m_rest.row(m_tets(e, a)) - m_rest.row(m_tets(e, 0))).transpose();
    for (int a = 0; a < 4; ++a)
      for (int b = a + 1; b < 4; ++b)
        longest = std::max(longest, (m_rest.row(m_tets(e, a)) - m_rest.row(m_tets(e, b))).norm());
    const double det = Dm.determinant();
    if (!(det > 1e-12 * longest * longest * longest))
      throw InputError(element_where(e), "non-positive or degenerate rest volume (6V = " + std::to_string(det) +
                                             " m^3); expected positively oriented nodes with det(D_m) > 0");
    const auto k = static_cast<std::size_t>(e);
    m_rest_shape_inverse[k] = Dm.inverse();
    m_volume[k] = det / 6.0;
    Mat6x12 B = Mat6x12::Zero();
    for (int a = 0; a < 4; ++a) {
      const Vec3 g = shape_gradient(m_rest_shape_inverse[k], a);
      const int c = 3 * a;
      B(0, c) = g.x();
      B(1, c + 1) = g.y();
      B(2, c + 2) = g.z();
      B(3, c + 1) = g.z();
      B(3, c + 2) = g.y();
      B(4, c) = g.z();
      B(4, c + 2) = g.x();
      B(5, c) = g.y();
      B(5, c + 1) = g.x();
    }
    m_strain_displacement[k] = B;
    m_stiffness[k] = m_volume[k] * B.transpose() * C * B;
  }
}

void CorotationalTetrahedra::element_kinematics(const ObjectState& state, Index e, Mat3& R, Vec12& u,
                                                const Mat3* remembered) const {
  const auto k = static_cast<std::size_t>(e);
  const auto x0 = state.positions.row(m_tets(e, 0));
  const auto X0 = m_rest.row(m_tets(e, 0));
  Mat3 Ds;
  for (int a = 1; a < 4; ++a) Ds.col(a - 1) = (state.positions.row(m_tets(e, a)) - x0).transpose();
  R = remembered != nullptr ? remembered[k] : polar_rotation(Ds * m_rest_shape_inverse[k]);
  // Centred at node 0 (K₀ annihilates translations, so this equals Rᵀx − X) to keep rounding
  // independent of where the mesh sits in space.
  u.segment<3>(0).setZero();
  for (int a = 1; a < 4; ++a)
    u.segment<3>(3 * a) = R.transpose() * Ds.col(a - 1) - (m_rest.row(m_tets(e, a)) - X0).transpose();
}

const Mat3* CorotationalTetrahedra::remembered_rotations(const ObjectState& state) const {
  const Positions& x = state.positions;
  if (!m_memo.valid || x.rows() != m_memo.positions.rows() || x.cols() != m_memo.positions.cols()) return nullptr;
  if (std::memcmp(x.data(), m_memo.positions.data(), sizeof(double) * static_cast<std::size_t>(x.size())) != 0)
    return nullptr;
  return m_memo.rotations.data();
}

double CorotationalTetrahedra::potential_energy(const ObjectState& state) const {
  ISONEEDLE_ASSERT(state.orientations.empty(), "tetrahedra take a 3-DOF state (no orientations)");
  ISONEEDLE_ASSERT(state.node_count() == m_rest.rows(), "state node count must match the rest mesh");
  double energy = 0.0;
  Mat3 R;
  Vec12 u;
  for (Index e = 0; e < m_tets.rows(); ++e) {
    element_kinematics(state, e, R, u);
    energy += 0.5 * u.dot(m_stiffness[static_cast<std::size_t>(e)] * u);
  }
  return energy;
}

void CorotationalTetrahedra::add_force(const ObjectState& state, Eigen::Ref<VectorX> f) const {
  ISONEEDLE_ASSERT(state.orientations.empty(), "tetrahedra take a 3-DOF state (no orientations)");
  ISONEEDLE_ASSERT(state.node_count() == m_rest.rows(), "state node count must match the rest mesh");
  add_force_elements(state, 0, m_tets.rows(), f);
}

void CorotationalTetrahedra::add_force_elements(const ObjectState& state, Index begin, Index end,
                                                Eigen::Ref<VectorX> f) const {
  ISONEEDLE_ASSERT(0 <= begin && begin <= end && end <= m_tets.rows(), "element range out of bounds");
  ISONEEDLE_ASSERT(f.size() == 3 * m_rest.rows(), "force vector must have 3 entries per node");
  const Mat3* remembered = remembered_rotations(state);
  Mat3 R;
  Vec12 u;
  for (Index e = begin; e < end; ++e) {
    element_kinematics(state, e, R, u, remembered);
    const Vec12 ku = m_stiffness[static_cast<std::size_t>(e)] * u;
    for (int a = 0; a < 4; ++a) f.segment<3>(3 * Index{m_tets(e, a)}) -= R * ku.segment<3>(3 * a);
  }
}

void CorotationalTetrahedra::add_stiffness(const ObjectState& state, double scale, Triplets& K) const {
  ISONEEDLE_ASSERT(state.orientations.empty(), "tetrahedra take a 3-DOF state (no orientations)");
  ISONEEDLE_ASSERT(state.node_count() == m_rest.rows(), "state node count must match the rest mesh");
  Mat3 R;
  Vec12 u;
  for (Index e = 0; e < m_tets.rows(); ++e) {
    element_kinematics(state, e, R, u);
    append_element_stiffness(e, R, u, m_stiffness[static_cast<std::size_t>(e)] * u, scale, K);
  }
}

void CorotationalTetrahedra::add_force_and_stiffness(const ObjectState& state, double scale, Eigen::Ref<VectorX> f,
                                                     Triplets& K) const {
  ISONEEDLE_ASSERT(state.orientations.empty(), "tetrahedra take a 3-DOF state (no orientations)");
  ISONEEDLE_ASSERT(state.node_count() == m_rest.rows(), "state node count must match the rest mesh");
  ISONEEDLE_ASSERT(f.size() == 3 * m_rest.rows(), "force vector must have 3 entries per node");
  const Mat3* remembered = remembered_rotations(state);
  Mat3 R;
  Vec12 u;
  for (Index e = 0; e < m_tets.rows(); ++e) {
    element_kinematics(state, e, R, u, remembered);  // one polar decomposition (or none) for both
    const Vec12 ku = m_stiffness[static_cast<std::size_t>(e)] * u;
    for (int a = 0; a < 4; ++a) f.segment<3>(3 * Index{m_tets(e, a)}) -= R * ku.segment<3>(3 * a);
    append_element_stiffness(e, R, u, ku, scale, K);
  }
}

void CorotationalTetrahedra::add_force_and_stiffness_elements(const ObjectState& state, double scale, Index begin,
                                                              Index end, Eigen::Ref<VectorX> f, Triplet* K) const {
  ISONEEDLE_ASSERT(0 <= begin && begin <= end && end <= m_tets.rows(), "element range out of bounds");
  ISONEEDLE_ASSERT(f.size() == 3 * m_rest.rows(), "force vector must have 3 entries per node");
  const Mat3* remembered = remembered_rotations(state);
  Mat3 R;
  Vec12 u;
  for (Index e = begin; e < end; ++e) {
    element_kinematics(state, e, R, u, remembered);
    const Vec12 ku = m_stiffness[static_cast<std::size_t>(e)] * u;
    for (int a = 0; a < 4; ++a) f.segment<3>(3 * Index{m_tets(e, a)}) -= R * ku.segment<3>(3 * a);
    write_element_stiffness(e, R, u, ku, scale, K + (e - begin) * 144);
  }
}

void CorotationalTetrahedra::append_element_stiffness(Index e, const Mat3& R, const Vec12& u, const Vec12& ku,
                                                      double scale, Triplets& K) const {
  const std::size_t at = K.size();
  K.resize(at + 144);  // within the capacity after the first assembly
  write_element_stiffness(e, R, u, ku, scale, K.data() + at);
}

void CorotationalTetrahedra::write_element_stiffness(Index e, const Mat3& R, const Vec12& u, const Vec12& ku,
                                                     double scale, Triplet* K) const {
  const auto k = static_cast<std::size_t>(e);
  const Mat12& K0 = m_stiffness[k];
  Mat12 Kw;
  // Kw = R K₀ Rᵀ (node blocks), the corotational tangent.
  for (int a = 0; a < 4; ++a)
    for (int b = 0; b < 4; ++b) Kw.block<3, 3>(3 * a, 3 * b) = R * K0.block<3, 3>(3 * a, 3 * b) * R.transpose();
  if (m_tangent == TetrahedronTangent::exact) {
    // ∂R/∂x term (docs/mechanics/tetrahedra.md §5): dR = R ω̂ with
    // ω = (tr(S) I − S)⁻¹ (g_a × Rᵀe_i) for a unit displacement of node a along axis i.
    // Corotated current edge vectors z_b = Rᵀ(x_b − x₀) = ū_b + (X_b − X₀).
    Vec12 z = u;
    for (int b = 1; b < 4; ++b) z.segment<3>(3 * b) += (m_rest.row(m_tets(e, b)) - m_rest.row(m_tets(e, 0))).transpose();
    // S = Rᵀ F = Z D_m⁻¹ with Z = [z₁ z₂ z₃].
    Mat3 Z;
    for (int b = 1; b < 4; ++b) Z.col(b - 1) = z.segment<3>(3 * b);
    const Mat3 Sym = Z * m_rest_shape_inverse[k];
    const Mat3 M_inv = (Sym.trace() * Mat3::Identity() - 0.5 * (Sym + Sym.transpose())).inverse();
    for (int a = 0; a < 4; ++a) {
      const Vec3 g = shape_gradient(m_rest_shape_inverse[k], a);
      for (int i = 0; i < 3; ++i) {
        const Vec3 omega = M_inv * g.cross(R.row(i).transpose());
        Vec12 w;
        for (int b = 0; b < 4; ++b) w.segment<3>(3 * b) = omega.cross(z.segment<3>(3 * b));
        const Vec12 kw = K0 * w;
        for (int b = 0; b < 4; ++b)
          Kw.block<3, 1>(3 * b, 3 * a + i) += R * (omega.cross(ku.segment<3>(3 * b)) - kw.segment<3>(3 * b));
      }
    }
  }
  for (int a = 0; a < 4; ++a) {
    const int ra = 3 * m_tets(e, a);
    for (int b = 0; b < 4; ++b) {
      const int cb = 3 * m_tets(e, b);
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) *K++ = Triplet(ra + i, cb + j, scale * Kw(3 * a + i, 3 * b + j));
    }
  }
}

void CorotationalTetrahedra::add_lumped_mass(Eigen::Ref<VectorX> m) const {
  ISONEEDLE_ASSERT(m.size() == 3 * m_rest.rows(), "mass vector must have 3 entries per node");
  for (Index e = 0; e < m_tets.rows(); ++e) {
    const double quarter = 0.25 * m_material.density * m_volume[static_cast<std::size_t>(e)];
    for (int a = 0; a < 4; ++a) m.segment<3>(3 * Index{m_tets(e, a)}).array() += quarter;
  }
}

std::vector<Mat3> CorotationalTetrahedra::element_rotations(const ObjectState& state) const {
  ISONEEDLE_ASSERT(state.node_count() == m_rest.rows(), "state node count must match the rest mesh");
  std::vector<Mat3> rotations(static_cast<std::size_t>(m_tets.rows()));
  Vec12 u;
  for (Index e = 0; e < m_tets.rows(); ++e) element_kinematics(state, e, rotations[static_cast<std::size_t>(e)], u);
  return rotations;
}

Mat3 CorotationalTetrahedra::element_stress(const ObjectState& state, Index e) const {
  ISONEEDLE_ASSERT(state.node_count() == m_rest.rows(), "state node count must match the rest mesh");
  ISONEEDLE_ASSERT(e >= 0 && e < m_tets.rows(), "element index out of range");
  Mat3 R;
  Vec12 u;
  element_kinematics(state, e, R, u);
  return corotated_stress(e, u);
}

Mat3 CorotationalTetrahedra::corotated_stress(Index e, const Vec12& u) const {
  const Eigen::Matrix<double, 6, 1> sigma = m_hooke * (m_strain_displacement[static_cast<std::size_t>(e)] * u);
  return voigt_to_tensor(sigma);
}

VectorX CorotationalTetrahedra::element_von_mises(const ObjectState& state) const {
  VectorX out(m_tets.rows());
  element_von_mises(state, out);
  return out;
}

void CorotationalTetrahedra::element_von_mises(const ObjectState& state, VectorX& out, TaskRunner* runner,
                                               bool remember_rotations) const {
  ISONEEDLE_ASSERT(state.node_count() == m_rest.rows(), "state node count must match the rest mesh");
  out.resize(m_tets.rows());
  const Index elements = m_tets.rows();
  const int tasks = element_task_count(runner, elements);
  Mat3* kept = nullptr;
  if (remember_rotations) {
    m_memo.valid = false;  // until every element's rotation is written
    m_memo.positions = state.positions;  // same size after the first call: no allocation
    m_memo.rotations.resize(static_cast<std::size_t>(elements));
    kept = m_memo.rotations.data();
  }
  auto range = [&](int t) {
    Mat3 R;
    Vec12 u;
    for (Index e = elements * t / tasks; e < elements * (t + 1) / tasks; ++e) {
      element_kinematics(state, e, R, u);
      if (kept != nullptr) kept[e] = R;
      out(e) = von_mises_stress(corotated_stress(e, u));
    }
  };
  if (tasks <= 1) range(0);
  else runner->for_each(tasks, range);
  if (remember_rotations) m_memo.valid = true;
}

}  // namespace isoneedle
