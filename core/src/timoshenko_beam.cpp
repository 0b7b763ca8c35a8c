#include "isoneedle/core/timoshenko_beam.hpp"

#include <cmath>
#include <numbers>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {

namespace {

using Mat12 = Eigen::Matrix<double, 12, 12>;
using Mat7x12 = Eigen::Matrix<double, 7, 12>;
using Mat3x12 = Eigen::Matrix<double, 3, 12>;
using Row12 = Eigen::Matrix<double, 1, 12>;
using Vec7 = Eigen::Matrix<double, 7, 1>;

/// Rows/columns of the 12×12 local stiffness kept by the corotational deformations
/// ū = [u₂, θ₁, θ₂] (the other five local DOFs are zero by construction of the frame).
constexpr int k_reduced_dofs[7] = {6, 3, 4, 5, 9, 10, 11};

Mat3 skew(const Vec3& v) {
  Mat3 s;
  s << 0.0, -v.z(), v.y(), v.z(), 0.0, -v.x(), -v.y(), v.x(), 0.0;
  return s;
}

/// a(t) = 1/t² − cot(t/2)/(2t), the [θ]×² coefficient of the inverse left Jacobian of SO(3);
/// Taylor series (through t¹⁰, relative error < 1e-16 for t < 0.3) avoids the cancellation near
/// zero. Coefficients from cot x = 1/x − x/3 − x³/45 − 2x⁵/945 − x⁷/4725 − 2x⁹/93555 − 1382x¹¹/638512875.
double jacobian_coefficient(double t) {
  if (t < 0.3) {
    const double t2 = t * t;
    return 1.0 / 12.0 +
           t2 * (1.0 / 720.0 +
                 t2 * (1.0 / 30240.0 + t2 * (1.0 / 1209600.0 + t2 * (1.0 / 47900160.0 + t2 * (691.0 / 1307674368000.0)))));
  }
  const double h = 0.5 * t;
  return 1.0 / (t * t) - std::cos(h) / (2.0 * t * std::sin(h));
}

/// a'(t)/t, with a from jacobian_coefficient (series: relative error < 1e-11 for t < 0.3, where
/// the closed form loses about as much to cancellation).
double jacobian_coefficient_derivative_over_t(double t) {
  if (t < 0.3) {
    const double t2 = t * t;
    return 1.0 / 360.0 +
           t2 * (1.0 / 7560.0 + t2 * (1.0 / 201600.0 + t2 * (1.0 / 5987520.0 + t2 * (691.0 / 130767436800.0))));
  }
  const double h = 0.5 * t;
  const double s = std::sin(h);
  const double t2 = t * t;
  return -2.0 / (t2 * t2) + std::cos(h) / (2.0 * t2 * t * s) + 1.0 / (4.0 * t2 * s * s);
}

/// Inverse left Jacobian of SO(3): δθ = J⁻¹(θ) δw maps a spatial (left) spin δw of exp(θ) to the
/// increment of its rotation vector, J⁻¹ = I − ½[θ]× + a(|θ|)[θ]×² (e.g. Barfoot 2017, §7.1.3).
Mat3 inverse_left_jacobian(const Vec3& theta) {
  const Mat3 s = skew(theta);
  return Mat3::Identity() - 0.5 * s + jacobian_coefficient(theta.norm()) * s * s;
}

/// ∂(J⁻ᵀ(θ) m)/∂θ for a fixed m, with J⁻ᵀ m = m + ½θ×m + a(θ(θ·m) − |θ|²m).
Mat3 inverse_left_jacobian_transpose_derivative(const Vec3& theta, const Vec3& m) {
  const double t = theta.norm();
  const double tm = theta.dot(m);
  const Vec3 w = theta * tm - theta.squaredNorm() * m;
  return -0.5 * skew(m) +
         jacobian_coefficient(t) * (theta * m.transpose() + tm * Mat3::Identity() - 2.0 * m * theta.transpose()) +
         jacobian_coefficient_derivative_over_t(t) * w * theta.transpose();
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Section

double BeamSection::area() const { return std::numbers::pi * radius * radius; }
double BeamSection::second_moment() const { return 0.25 * std::numbers::pi * std::pow(radius, 4); }
double BeamSection::polar_moment() const { return 2.0 * second_moment(); }
double BeamSection::shear_modulus() const { return young_modulus / (2.0 * (1.0 + poisson_ratio)); }
double BeamSection::shear_coefficient() const { return 6.0 * (1.0 + poisson_ratio) / (7.0 + 6.0 * poisson_ratio); }

void validate(const BeamSection& s, const std::string& where) {
  if (!std::isfinite(s.young_modulus) || s.young_modulus <= 0.0)
    throw InputError(where, "Young's modulus must be finite and > 0 Pa, got " + std::to_string(s.young_modulus));
  if (!std::isfinite(s.poisson_ratio) || s.poisson_ratio <= -1.0 || s.poisson_ratio >= 0.5)
    throw InputError(where, "Poisson ratio must be in (-1, 0.5), got " + std::to_string(s.poisson_ratio));
  if (!std::isfinite(s.radius) || s.radius <= 0.0)
    throw InputError(where, "radius must be finite and > 0 m, got " + std::to_string(s.radius));
  if (!std::isfinite(s.density) || s.density <= 0.0)
    throw InputError(where, "density must be finite and > 0 kg/m^3, got " + std::to_string(s.density));
}

Eigen::Matrix<double, 12, 12> timoshenko_local_stiffness(double L, const BeamSection& s) {
  validate(s);
  if (!std::isfinite(L) || L <= 0.0)
    throw InputError("beam element", "length must be finite and > 0 m, got " + std::to_string(L));
  const double E = s.young_modulus, G = s.shear_modulus(), A = s.area(), I = s.second_moment();
  const double J = s.polar_moment(), kappa = s.shear_coefficient();
  const double phi = 12.0 * E * I / (kappa * G * A * L * L);
  Mat12 K = Mat12::Zero();
  const double ea = E * A / L, gj = G * J / L;
  K(0, 0) = K(6, 6) = ea;
  K(0, 6) = K(6, 0) = -ea;
  K(3, 3) = K(9, 9) = gj;
  K(3, 9) = K(9, 3) = -gj;
  const double c = E * I / ((1.0 + phi) * L * L * L);
  const double k1 = 12.0 * c, k2 = 6.0 * L * c, k3 = (4.0 + phi) * L * L * c, k4 = (2.0 - phi) * L * L * c;
  // Bending in the x–y plane: (v, θz) with θz = dv/dx.
  {
    const int d[4] = {1, 5, 7, 11};
    const double k[4][4] = {{k1, k2, -k1, k2}, {k2, k3, -k2, k4}, {-k1, -k2, k1, -k2}, {k2, k4, -k2, k3}};
    for (int i = 0; i < 4; ++i)
      for (int j = 0; j < 4; ++j) K(d[i], d[j]) = k[i][j];
  }
  // Bending in the x–z plane: (w, θy) with θy = −dw/dx, hence the flipped coupling signs.
  {
    const int d[4] = {2, 4, 8, 10};
    const double k[4][4] = {{k1, -k2, -k1, -k2}, {-k2, k3, k2, k4}, {-k1, k2, k1, k2}, {-k2, k4, k2, k3}};
    for (int i = 0; i < 4; ++i)
      for (int j = 0; j < 4; ++j) K(d[i], d[j]) = k[i][j];
  }
  return K;
}

// ---------------------------------------------------------------------------------------------
// Corotational beams

struct CorotationalBeams::Kinematics {
  Index node[2];
  double length;            ///< current chord ℓ
  Mat3 frame;               ///< R_r = [r₁ r₂ r₃]
  Vec3 q_node[2];           ///< q_k = R̃_k e₂
  Vec3 q;                   ///< ½(q_a + q_b)
  Vec3 theta[2];            ///< θ̄_a, θ̄_b
  Mat3 jinv[2];             ///< J⁻¹(θ̄_k)
  Vec7 u;                   ///< ū
  Mat3x12 omega;            ///< ω̄ = Ω d: corotated-frame spin in its own axes
  Mat7x12 B;                ///< ∂ū/∂d
};

CorotationalBeams::CorotationalBeams(const ObjectState& rest, const Edges& edges, const BeamSection& section,
                                     BeamTangent tangent)
    : CorotationalBeams(rest.positions, rest.orientations, edges, section, tangent) {}

CorotationalBeams::CorotationalBeams(const Positions& rest_positions, const std::vector<Quat>& rest_orientations,
                                     const Edges& edges, const BeamSection& section, BeamTangent tangent)
    : m_node_count(rest_positions.rows()), m_edges(edges), m_section(section), m_tangent(tangent) {
  validate(section);
  if (static_cast<Index>(rest_orientations.size()) != m_node_count)
    throw InputError("beam rest state", "expected one orientation per node (" + std::to_string(m_node_count) +
                                            "), got " + std::to_string(rest_orientations.size()));
  for (Index i = 0; i < m_node_count; ++i) {
    if (!rest_positions.row(i).allFinite())
      throw InputError("node " + std::to_string(i), "rest position is not finite");
    const double n = rest_orientations[static_cast<std::size_t>(i)].norm();
    if (!std::isfinite(n) || n < 1e-12)
      throw InputError("node " + std::to_string(i), "rest orientation quaternion is zero or not finite");
  }
  const Index ne = edges.rows();
  m_rest_length.reserve(static_cast<std::size_t>(ne));
  m_reduced_stiffness.reserve(static_cast<std::size_t>(ne));
  m_offsets.reserve(static_cast<std::size_t>(ne));
  for (Index e = 0; e < ne; ++e) {
    const std::string where = "element " + std::to_string(e);
    const int a = edges(e, 0), b = edges(e, 1);
    if (a < 0 || b < 0 || a >= m_node_count || b >= m_node_count)
      throw InputError(where, "node index out of range [0, " + std::to_string(m_node_count) + ")");
    if (a == b) throw InputError(where, "both ends are node " + std::to_string(a));
    const Vec3 chord = (rest_positions.row(b) - rest_positions.row(a)).transpose();
    const double l0 = chord.norm();
    if (!(l0 > 1e-12))
      throw InputError(where, "rest length " + std::to_string(l0) + " m between nodes " + std::to_string(a) +
                                  " and " + std::to_string(b) + " must be > 1e-12 m");
    // Rest element frame E₀: x along the chord, y from the node-a frame axis most orthogonal to it
    // (any choice is equivalent for a circular section; this one keeps E₀ close to the node frame).
    const Quat qa = rest_orientations[static_cast<std::size_t>(a)].normalized();
    const Quat qb = rest_orientations[static_cast<std::size_t>(b)].normalized();
    const Mat3 Ra = qa.toRotationMatrix();
    const Vec3 e1 = chord / l0;
    int best = 0;
    for (int c = 1; c < 3; ++c)
      if (std::abs(Ra.col(c).dot(e1)) < std::abs(Ra.col(best).dot(e1))) best = c;
    const Vec3 e2 = (Ra.col(best) - Ra.col(best).dot(e1) * e1).normalized();
    Mat3 E0;
    E0.col(0) = e1;
    E0.col(1) = e2;
    E0.col(2) = e1.cross(e2);
    const Quat qe(E0);
    m_offsets.push_back({(qa.conjugate() * qe).normalized(), (qb.conjugate() * qe).normalized()});
    m_rest_length.push_back(l0);
    const Mat12 K = timoshenko_local_stiffness(l0, section);
    Mat7 Kr;
    for (int i = 0; i < 7; ++i)
      for (int j = 0; j < 7; ++j) Kr(i, j) = K(k_reduced_dofs[i], k_reduced_dofs[j]);
    m_reduced_stiffness.push_back(Kr);
  }
}

void CorotationalBeams::check_state(const ObjectState& state) const {
  ISONEEDLE_ASSERT(state.positions.rows() == m_node_count, "beam state has a different node count");
  ISONEEDLE_ASSERT(static_cast<Index>(state.orientations.size()) == m_node_count,
                   "beam state needs one orientation per node");
}

void CorotationalBeams::element_kinematics(const ObjectState& state, Index e, Kinematics& k, bool need_b) const {
  const auto& off = m_offsets[static_cast<std::size_t>(e)];
  k.node[0] = m_edges(e, 0);
  k.node[1] = m_edges(e, 1);
  Quat triad[2];
  for (int s = 0; s < 2; ++s) {
    triad[s] = (state.orientations[static_cast<std::size_t>(k.node[s])].normalized() * off[static_cast<std::size_t>(s)]);
    k.q_node[s] = triad[s].toRotationMatrix().col(1);
  }
  const Vec3 d = (state.positions.row(k.node[1]) - state.positions.row(k.node[0])).transpose();
  k.length = d.norm();
  if (!(k.length > 0.0) || !std::isfinite(k.length))
    throw NumericalError("element " + std::to_string(e) + ": current chord length is zero or not finite");
  const Vec3 r1 = d / k.length;
  k.q = 0.5 * (k.q_node[0] + k.q_node[1]);
  const Vec3 n = r1.cross(k.q);
  const double nn = n.norm();
  if (!(nn > 1e-12))
    throw NumericalError("element " + std::to_string(e) + ": mean node axis is parallel to the chord (beam kinked 90°)");
  const Vec3 r3 = n / nn;
  const Vec3 r2 = r3.cross(r1);
  k.frame.col(0) = r1;
  k.frame.col(1) = r2;
  k.frame.col(2) = r3;
  const Quat qr(k.frame);
  k.u(0) = k.length - m_rest_length[static_cast<std::size_t>(e)];
  for (int s = 0; s < 2; ++s) {
    k.theta[s] = quaternion_to_rotation_vector(qr.conjugate() * triad[s]);
    k.u.segment<3>(1 + 3 * s) = k.theta[s];
  }
  if (!need_b) return;

  // Spin of the corotated frame in its own axes, ω̄ = Ω d (derivation: docs/mechanics/beam.md §3):
  // ω̄₂ = −r₃·Δ/ℓ, ω̄₃ = r₂·Δ/ℓ (Δ = δx_b − δx_a), ω̄₁ = c Σ_k (q_k×r₃)·δθ_k − η r₃·Δ/ℓ.
  const double qr2 = k.q.dot(r2);  // = |r₁ × q| > 0
  const double eta = k.q.dot(r1) / qr2;
  const double c = 0.5 / qr2;
  const double inv_l = 1.0 / k.length;
  k.omega.setZero();
  k.omega.block<1, 3>(0, 0) = eta * inv_l * r3.transpose();
  k.omega.block<1, 3>(0, 6) = -eta * inv_l * r3.transpose();
  k.omega.block<1, 3>(0, 3) = c * k.q_node[0].cross(r3).transpose();
  k.omega.block<1, 3>(0, 9) = c * k.q_node[1].cross(r3).transpose();
  k.omega.block<1, 3>(1, 0) = inv_l * r3.transpose();
  k.omega.block<1, 3>(1, 6) = -inv_l * r3.transpose();
  k.omega.block<1, 3>(2, 0) = -inv_l * r2.transpose();
  k.omega.block<1, 3>(2, 6) = inv_l * r2.transpose();

  k.B.setZero();
  k.B.block<1, 3>(0, 0) = -r1.transpose();
  k.B.block<1, 3>(0, 6) = r1.transpose();
  for (int s = 0; s < 2; ++s) {
    k.jinv[s] = inverse_left_jacobian(k.theta[s]);
    Mat3x12 rel = -k.omega;  // R_rᵀ(δθ_k − δw_r) = R_rᵀ E_k d − Ω d
    rel.block<3, 3>(0, 3 + 6 * s) += k.frame.transpose();
    k.B.block<3, 12>(1 + 3 * s, 0) = k.jinv[s] * rel;
  }
}

double CorotationalBeams::potential_energy(const ObjectState& state) const {
  check_state(state);
  Kinematics k;
  double energy = 0.0;
  for (Index e = 0; e < element_count(); ++e) {
    element_kinematics(state, e, k, false);
    energy += 0.5 * k.u.dot(m_reduced_stiffness[static_cast<std::size_t>(e)] * k.u);
  }
  return energy;
}

void CorotationalBeams::add_force(const ObjectState& state, Eigen::Ref<VectorX> f) const {
  check_state(state);
  ISONEEDLE_ASSERT(f.size() == 6 * m_node_count, "force vector must have 6 entries per node");
  Kinematics k;
  for (Index e = 0; e < element_count(); ++e) {
    element_kinematics(state, e, k, true);
    const Vec7 fl = m_reduced_stiffness[static_cast<std::size_t>(e)] * k.u;
    const Eigen::Matrix<double, 12, 1> fe = -k.B.transpose() * fl;
    f.segment<6>(6 * k.node[0]) += fe.head<6>();
    f.segment<6>(6 * k.node[1]) += fe.tail<6>();
  }
}

Eigen::Matrix<double, 7, 1> CorotationalBeams::local_deformation(const ObjectState& state, Index e) const {
  check_state(state);
  ISONEEDLE_ASSERT(e >= 0 && e < element_count(), "element index out of range");
  Kinematics k;
  element_kinematics(state, e, k, false);
  return k.u;
}

Eigen::Matrix<double, 7, 1> CorotationalBeams::local_forces(const ObjectState& state, Index e) const {
  return m_reduced_stiffness[static_cast<std::size_t>(e)] * local_deformation(state, e);
}

CorotationalBeams::Mat12 CorotationalBeams::element_tangent(const ObjectState& state, Index e,
                                                            BeamTangent tangent) const {
  check_state(state);
  ISONEEDLE_ASSERT(e >= 0 && e < element_count(), "element index out of range");
  Kinematics k;
  element_kinematics(state, e, k, true);
  const Mat7& Kr = m_reduced_stiffness[static_cast<std::size_t>(e)];
  Mat12 K = k.B.transpose() * Kr * k.B;
  if (tangent == BeamTangent::material) return K;

  // Geometric part ∂(Bᵀ m)/∂d at fixed m = K_r ū (docs/mechanics/beam.md §5).
  const Vec7 m = Kr * k.u;
  const Vec3 r1 = k.frame.col(0), r2 = k.frame.col(1), r3 = k.frame.col(2);
  const double l = k.length, inv_l = 1.0 / l;
  // Axial row: δ(±r₁) = ±(I − r₁r₁ᵀ)Δ/ℓ.
  const Mat3 P = (Mat3::Identity() - r1 * r1.transpose()) * (m(0) * inv_l);
  K.block<3, 3>(0, 0) += P;
  K.block<3, 3>(0, 6) -= P;
  K.block<3, 3>(6, 0) -= P;
  K.block<3, 3>(6, 6) += P;

  const Mat3x12 spin = k.frame * k.omega;  // δw_r (world) = R_r Ω d
  Vec3 V = Vec3::Zero();
  for (int s = 0; s < 2; ++s) {
    const Vec3 ms = m.segment<3>(1 + 3 * s);
    const Vec3 v = k.jinv[s].transpose() * ms;
    V += v;
    // δ(J⁻ᵀ(θ̄) m) through δθ̄ = B_θ d, mapped by (E_kᵀR_r − Ωᵀ).
    Eigen::Matrix<double, 12, 3> C = -k.omega.transpose();
    C.block<3, 3>(3 + 6 * s, 0) += k.frame;
    K += C * inverse_left_jacobian_transpose_derivative(k.theta[s], ms) * k.B.block<3, 12>(1 + 3 * s, 0);
    // δ(R_r v) = δw_r × (R_r v).
    K.block<3, 12>(3 + 6 * s, 0) -= skew(k.frame * v) * spin;
  }
  // −δ(Ωᵀ V) at fixed V.
  const Mat3x12 dr1 = -skew(r1) * spin, dr2 = -skew(r2) * spin, dr3 = -skew(r3) * spin;
  Row12 dl = Row12::Zero();
  dl.segment<3>(0) = -r1.transpose();
  dl.segment<3>(6) = r1.transpose();
  Mat3x12 dq = Mat3x12::Zero(), dq_node[2] = {Mat3x12::Zero(), Mat3x12::Zero()};
  for (int s = 0; s < 2; ++s) {
    dq_node[s].block<3, 3>(0, 3 + 6 * s) = -skew(k.q_node[s]);
    dq += 0.5 * dq_node[s];
  }
  const double qr2 = k.q.dot(r2);
  const double eta = k.q.dot(r1) / qr2;
  const double c = 0.5 / qr2;
  const Row12 dqr1 = k.q.transpose() * dr1 + r1.transpose() * dq;
  const Row12 dqr2 = k.q.transpose() * dr2 + r2.transpose() * dq;
  const Row12 deta = (dqr1 - eta * dqr2) / qr2;
  const Row12 dc = -2.0 * c * c * dqr2;
  const Mat3x12 dr3_l = dr3 * inv_l - r3 * dl * (inv_l * inv_l);
  const Mat3x12 dr2_l = dr2 * inv_l - r2 * dl * (inv_l * inv_l);
  const Mat3x12 da = V(0) * (r3 * inv_l * deta + eta * dr3_l) + V(1) * dr3_l - V(2) * dr2_l;
  K.block<3, 12>(0, 0) -= da;
  K.block<3, 12>(6, 0) += da;
  for (int s = 0; s < 2; ++s) {
    const Vec3 qs = k.q_node[s];
    K.block<3, 12>(3 + 6 * s, 0) -= V(0) * (qs.cross(r3) * dc + c * (skew(qs) * dr3 - skew(r3) * dq_node[s]));
  }
  return K;
}

void CorotationalBeams::add_stiffness(const ObjectState& state, double scale, Triplets& K) const {
  for (Index e = 0; e < element_count(); ++e) {
    const Mat12 Ke = element_tangent(state, e, m_tangent);
    const int base[2] = {6 * m_edges(e, 0), 6 * m_edges(e, 1)};
    for (int i = 0; i < 12; ++i)
      for (int j = 0; j < 12; ++j) K.emplace_back(base[i / 6] + i % 6, base[j / 6] + j % 6, scale * Ke(i, j));
  }
}

void CorotationalBeams::add_lumped_mass(Eigen::Ref<VectorX> m) const {
  ISONEEDLE_ASSERT(m.size() == 6 * m_node_count, "mass vector must have 6 entries per node");
  const double rho = m_section.density, A = m_section.area(), J = m_section.polar_moment();
  for (Index e = 0; e < element_count(); ++e) {
    const double l = rest_length(e);
    const double translational = 0.5 * rho * A * l;
    const double rotational = rho * A * l * l * l / 78.0 + 0.5 * rho * J * l;
    for (int s = 0; s < 2; ++s) {
      const Index n = m_edges(e, s);
      m.segment<3>(6 * n).array() += translational;
      m.segment<3>(6 * n + 3).array() += rotational;
    }
  }
}

}  // namespace isoneedle
