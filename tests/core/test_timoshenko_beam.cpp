// Corotational Timoshenko beams: local stiffness, force = −∂E/∂x, tangent vs finite differences,
// rigid-motion invariance, analytic cantilevers (with shear), the full-circle large-rotation test,
// the needle helpers and bad input.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>

#include <Eigen/Dense>

#include "isoneedle/core/error.hpp"
#include "isoneedle/core/needle.hpp"
#include "isoneedle/core/state.hpp"
#include "isoneedle/core/timoshenko_beam.hpp"
#include "support/seeded.hpp"

namespace isoneedle {
namespace {

constexpr double pi = std::numbers::pi;

const BeamSection k_test_section{1e6, 0.3, 0.05, 1000.0};

Vec3 random_unit(std::mt19937& rng) {
  std::normal_distribution<double> n(0.0, 1.0);
  Vec3 v;
  do v = Vec3(n(rng), n(rng), n(rng));
  while (v.norm() < 1e-3);
  return v.normalized();
}

Quat random_rotation(std::mt19937& rng, double max_angle) {
  std::uniform_real_distribution<double> u(0.0, max_angle);
  return Quat(Eigen::AngleAxisd(u(rng), random_unit(rng)));
}

/// A stress-free rest shape of `n` elements, total length ≈ 1 m: a wiggly chain with random
/// node frames (exercises the rest offsets).
ObjectState random_rest(std::mt19937& rng, int n) {
  std::uniform_real_distribution<double> u(-0.3, 0.3);
  ObjectState s;
  s.positions.resize(n + 1, 3);
  s.positions.row(0).setZero();
  for (int i = 0; i < n; ++i) {
    const Vec3 dir = (Vec3::UnitX() + Vec3(u(rng), u(rng), u(rng))).normalized();
    s.positions.row(i + 1) = s.positions.row(i) + dir.transpose() / n;
  }
  for (int i = 0; i <= n; ++i) s.orientations.push_back(random_rotation(rng, pi));
  s.velocity = VectorX::Zero(6 * (n + 1));
  return s;
}

/// Applies the rigid motion x ↦ R x + t, q ↦ R q.
void rigid_motion(ObjectState& s, const Quat& R, const Vec3& t) {
  const Mat3 Rm = R.toRotationMatrix();
  for (Index i = 0; i < s.node_count(); ++i) {
    s.positions.row(i) = (Rm * s.positions.row(i).transpose() + t).transpose();
    s.orientations[static_cast<std::size_t>(i)] = (R * s.orientations[static_cast<std::size_t>(i)]).normalized();
  }
}

/// Large rigid motion plus a random deformation: translations ~`scale`·0.1/n m, rotations up to
/// `scale`·0.8 rad per node.
ObjectState random_deformed(std::mt19937& rng, const ObjectState& rest, double scale) {
  ObjectState s = rest;
  rigid_motion(s, random_rotation(rng, pi), random_unit(rng));
  const int n = static_cast<int>(rest.node_count()) - 1;
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  VectorX dx(s.dof_count());
  for (Index i = 0; i < s.node_count(); ++i) {
    for (int c = 0; c < 3; ++c) dx(6 * i + c) = scale * 0.1 / n * u(rng);
    dx.segment<3>(6 * i + 3) = scale * 0.8 * std::abs(u(rng)) * random_unit(rng);
  }
  apply_increment(s, dx);
  return s;
}

VectorX force(const ForceField& ff, const ObjectState& s) {
  VectorX f = VectorX::Zero(s.dof_count());
  ff.add_force(s, f);
  return f;
}

MatrixX dense_stiffness(const ForceField& ff, const ObjectState& s, double scale = 1.0) {
  Triplets t;
  ff.add_stiffness(s, scale, t);
  MatrixX K = MatrixX::Zero(s.dof_count(), s.dof_count());
  for (const auto& e : t) K(e.row(), e.col()) += e.value();
  return K;
}

/// max |a − b| over the translational (rotational) entries relative to max |b| over the same
/// entries, the larger of the two: forces (N) and moments (N·m) are compared on their own scales.
double relative_error_by_kind(const VectorX& a, const VectorX& b) {
  double err[2] = {0, 0}, ref[2] = {0, 0};
  for (Index i = 0; i < a.size(); ++i) {
    const int kind = (i % 6) / 3;
    err[kind] = std::max(err[kind], std::abs(a(i) - b(i)));
    ref[kind] = std::max(ref[kind], std::abs(b(i)));
  }
  return std::max(err[0] / ref[0], err[1] / ref[1]);
}

/// max |D (A − B) D| with D = diag(S_ii^(-1/2)), S a positive-diagonal reference stiffness: a
/// tangent error measured per entry against the stiffness scale of its row and column DOFs
/// (N/m, N, N·m/rad mix otherwise).
double scaled_matrix_error(const MatrixX& A, const MatrixX& B, const MatrixX& S) {
  const VectorX d = S.diagonal().cwiseAbs().cwiseSqrt().cwiseInverse();
  return (d.asDiagonal() * (A - B) * d.asDiagonal()).cwiseAbs().maxCoeff();
}

ObjectState perturbed(const ObjectState& s, Index dof, double h) {
  ObjectState p = s;
  VectorX dx = VectorX::Zero(s.dof_count());
  dx(dof) = h;
  apply_increment(p, dx);
  return p;
}

// ---------------------------------------------------------------------------------------------

TEST(TimoshenkoLocalStiffness, SymmetricWithSixRigidModesAndShearParameter) {
  const double L = 0.3;
  const auto K = timoshenko_local_stiffness(L, k_test_section);
  EXPECT_LT((K - K.transpose()).norm(), 1e-12 * K.norm());
  // Rigid modes: 3 translations and 3 small rotations (u = ω × x with nodes at x = 0 and x = L).
  for (int axis = 0; axis < 3; ++axis) {
    Eigen::Matrix<double, 12, 1> t = Eigen::Matrix<double, 12, 1>::Zero();
    t(axis) = t(6 + axis) = 1.0;
    EXPECT_LT((K * t).norm(), 1e-12 * K.norm());
    Vec3 w = Vec3::Zero();
    w(axis) = 1.0;
    Eigen::Matrix<double, 12, 1> r = Eigen::Matrix<double, 12, 1>::Zero();
    r.segment<3>(3) = w;
    r.segment<3>(9) = w;
    r.segment<3>(6) = w.cross(Vec3(L, 0, 0));
    EXPECT_LT((K * r).norm(), 1e-12 * K.norm()) << "rotation about axis " << axis;
  }
  // Eigenvalues: exactly 6 (numerically) zero, the rest positive.
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 12, 12>> eig(K);
  int zeros = 0;
  for (int i = 0; i < 12; ++i) {
    EXPECT_GT(eig.eigenvalues()(i), -1e-10 * eig.eigenvalues().maxCoeff());
    if (eig.eigenvalues()(i) < 1e-10 * eig.eigenvalues().maxCoeff()) ++zeros;
  }
  EXPECT_EQ(zeros, 6);
  // Entries with Φ = 12EI/(κGA L²).
  const auto& s = k_test_section;
  const double phi = 12.0 * s.young_modulus * s.second_moment() /
                     (s.shear_coefficient() * s.shear_modulus() * s.area() * L * L);
  const double c = s.young_modulus * s.second_moment() / ((1.0 + phi) * L * L * L);
  EXPECT_NEAR(K(1, 1), 12.0 * c, 1e-12 * K(1, 1));
  EXPECT_NEAR(K(5, 5), (4.0 + phi) * L * L * c, 1e-12 * K(5, 5));
  EXPECT_NEAR(K(5, 11), (2.0 - phi) * L * L * c, 1e-12 * K(5, 5));
  EXPECT_NEAR(K(2, 4), -6.0 * L * c, 1e-12 * K(2, 2));
  EXPECT_NEAR(s.shear_coefficient(), 6.0 * 1.3 / (7.0 + 1.8), 1e-15);
}

class BeamRandom : public ::testing::TestWithParam<std::tuple<int, double>> {};

TEST_P(BeamRandom, ForceIsMinusEnergyGradient) {
  SEEDED_RNG(rng);
  const auto [n, scale] = GetParam();
  for (int trial = 0; trial < 3; ++trial) {
    const ObjectState rest = random_rest(rng, n);
    const CorotationalBeams beams(rest, chain_edges(n), k_test_section);
    const ObjectState s = random_deformed(rng, rest, scale);
    const VectorX f = force(beams, s);
    ASSERT_GT(f.norm(), 0.0);
    const double h = 1e-6;
    VectorX fd(s.dof_count());
    for (Index i = 0; i < s.dof_count(); ++i)
      fd(i) = -(beams.potential_energy(perturbed(s, i, h)) - beams.potential_energy(perturbed(s, i, -h))) / (2 * h);
    EXPECT_LT(relative_error_by_kind(fd, f), 1e-6)
        << "elements " << n << " trial " << trial << "\nf  = " << f.transpose() << "\nfd = " << fd.transpose();
    // Linear momentum balance: the internal translational forces sum to zero.
    Vec3 sum = Vec3::Zero();
    for (Index i = 0; i < s.node_count(); ++i) sum += f.segment<3>(6 * i);
    EXPECT_LT(sum.norm(), 1e-10 * f.norm());
  }
}

TEST_P(BeamRandom, ConsistentTangentMatchesForceDifferences) {
  SEEDED_RNG(rng);
  const auto [n, scale] = GetParam();
  for (int trial = 0; trial < 3; ++trial) {
    const ObjectState rest = random_rest(rng, n);
    const CorotationalBeams beams(rest, chain_edges(n), k_test_section, BeamTangent::consistent);
    const ObjectState s = random_deformed(rng, rest, scale);
    const MatrixX K = dense_stiffness(beams, s);
    const double h = 1e-6;
    MatrixX fd(s.dof_count(), s.dof_count());
    for (Index j = 0; j < s.dof_count(); ++j)
      fd.col(j) = -(force(beams, perturbed(s, j, h)) - force(beams, perturbed(s, j, -h))) / (2 * h);
    const MatrixX Km = [&] {
      CorotationalBeams m = beams;
      m.set_tangent(BeamTangent::material);
      return dense_stiffness(m, s);
    }();
    EXPECT_LT(scaled_matrix_error(fd, K, Km), 1e-6)
        << "elements " << n << " trial " << trial << "\nK - fd =\n" << (K - fd);
    // The geometric part matters here (so the test could tell the material tangent apart).
    EXPECT_GT(scaled_matrix_error(fd, Km, Km), 1e-3 * scale);
  }
}

TEST_P(BeamRandom, MaterialTangentIsSymmetricPositiveSemidefinite) {
  SEEDED_RNG(rng);
  const auto [n, scale] = GetParam();
  const ObjectState rest = random_rest(rng, n);
  const CorotationalBeams beams(rest, chain_edges(n), k_test_section);
  const ObjectState s = random_deformed(rng, rest, scale);
  const MatrixX K = dense_stiffness(beams, s, 2.5);
  EXPECT_LT((K - K.transpose()).cwiseAbs().maxCoeff(), 1e-12 * K.cwiseAbs().maxCoeff());
  Eigen::SelfAdjointEigenSolver<MatrixX> eig(K);
  const double top = eig.eigenvalues().maxCoeff();
  EXPECT_GT(eig.eigenvalues().minCoeff(), -1e-10 * top);
  int zeros = 0;
  for (Index i = 0; i < K.rows(); ++i)
    if (eig.eigenvalues()(i) < 1e-10 * top) ++zeros;
  EXPECT_EQ(zeros, 6) << "a connected chain has exactly 6 rigid modes";
  // add_stiffness applies `scale`.
  EXPECT_NEAR((K - 2.5 * dense_stiffness(beams, s)).norm(), 0.0, 1e-12 * K.norm());
}

INSTANTIATE_TEST_SUITE_P(ElementsAndDeformation, BeamRandom,
                         ::testing::Values(std::make_tuple(1, 1.0), std::make_tuple(3, 1.0),
                                           std::make_tuple(1, 0.05), std::make_tuple(3, 0.05)));

TEST(CorotationalBeams, RigidMotionGivesZeroEnergyAndForce) {
  SEEDED_RNG(rng);
  const int n = 3;
  const ObjectState rest = random_rest(rng, n);
  const CorotationalBeams beams(rest, chain_edges(n), k_test_section, BeamTangent::consistent);
  const double EA = k_test_section.young_modulus * k_test_section.area();
  std::vector<Quat> rotations;
  for (int i = 0; i < 6; ++i) rotations.push_back(random_rotation(rng, pi));
  rotations.push_back(Quat(0.0, 0.0, 0.0, 1.0));                       // exactly π about z
  const Vec3 a = random_unit(rng);
  rotations.push_back(Quat(0.0, a.x(), a.y(), a.z()));                 // exactly π about a random axis
  rotations.push_back(Quat(Eigen::AngleAxisd(pi, random_unit(rng))));  // π via AngleAxis
  for (const Quat& R : rotations) {
    ObjectState s = rest;
    rigid_motion(s, R, 3.0 * random_unit(rng));
    EXPECT_LT(beams.potential_energy(s), 1e-24 * EA) << "rotation " << R.coeffs().transpose();
    EXPECT_LT(force(beams, s).cwiseAbs().maxCoeff(), 1e-9 * EA) << "rotation " << R.coeffs().transpose();
    // With zero internal force the material tangent is the exact one.
    CorotationalBeams m = beams;
    m.set_tangent(BeamTangent::material);
    const MatrixX Kc = dense_stiffness(beams, s), Km = dense_stiffness(m, s);
    EXPECT_LT((Kc - Km).cwiseAbs().maxCoeff(), 1e-9 * Km.cwiseAbs().maxCoeff());
  }
}

TEST(CorotationalBeams, StiffnessTripletOrderDependsOnTopologyOnly) {
  SEEDED_RNG(rng);
  const ObjectState rest = random_rest(rng, 3);
  const CorotationalBeams beams(rest, chain_edges(3), k_test_section);
  Triplets a, b;
  beams.add_stiffness(rest, 1.0, a);
  beams.add_stiffness(random_deformed(rng, rest, 1.0), 1.0, b);
  ASSERT_EQ(a.size(), 3u * 144u);
  ASSERT_EQ(a.size(), b.size());
  for (std::size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].row(), b[i].row());
    EXPECT_EQ(a[i].col(), b[i].col());
  }
}

// ---------------------------------------------------------------------------------------------
// Analytic solutions (linear regime): one Newton step from rest with the rest tangent.

/// Solves K_ff d_f = f_ext,f for a cantilever clamped at node 0 (6 DOFs removed), with one step of
/// iterative refinement; returns the full displacement vector.
VectorX cantilever_linear_solve(const CorotationalBeams& beams, const ObjectState& rest, const VectorX& f_ext) {
  const MatrixX K = dense_stiffness(beams, rest);
  const Index n = K.rows() - 6;
  const MatrixX Kff = K.bottomRightCorner(n, n);
  const VectorX b = f_ext.tail(n);
  Eigen::FullPivLU<MatrixX> lu(Kff);
  VectorX d = lu.solve(b);
  d += lu.solve(b - Kff * d);
  VectorX full = VectorX::Zero(K.rows());
  full.tail(n) = d;
  return full;
}

struct CantileverCase {
  double length;
  int edges;
  BeamSection section;
};

void check_cantilever(const CantileverCase& c, const Vec3& direction, const Vec3& load_dir) {
  NeedleParameters p;
  p.length = c.length;
  p.edges = c.edges;
  p.section = c.section;
  const ObjectState rest = straight_needle_state(Vec3(0.1, -0.2, 0.3), direction, p);
  const CorotationalBeams beams = needle_beams(rest, p);
  const auto& s = c.section;
  const double L = c.length, E = s.young_modulus, I = s.second_moment(), A = s.area();
  const double G = s.shear_modulus(), J = s.polar_moment(), kGA = s.shear_coefficient() * G * A;
  const Vec3 axis = direction.normalized();
  const Vec3 t = (load_dir - load_dir.dot(axis) * axis).normalized();  // transverse
  const Index tip = 6 * c.edges;
  const double P = 1e-6 * E * I / (L * L);  // tiny: linear regime
  VectorX f = VectorX::Zero(rest.dof_count());
  // Transverse tip force.
  f.segment<3>(tip) = P * t;
  VectorX d = cantilever_linear_solve(beams, rest, f);
  const double bending = P * L * L * L / (3 * E * I), shear = P * L / kGA;
  EXPECT_NEAR(d.segment<3>(tip).dot(t), bending + shear, 1e-8 * (bending + shear));
  EXPECT_LT((d.segment<3>(tip) - d.segment<3>(tip).dot(t) * t).norm(), 1e-8 * (bending + shear));
  const Vec3 rot = d.segment<3>(tip + 3);
  const Vec3 expected_rot = P * L * L / (2 * E * I) * axis.cross(t);
  EXPECT_LT((rot - expected_rot).norm(), 1e-8 * expected_rot.norm()) << rot.transpose();
  // The test can tell shear from no shear (Euler–Bernoulli), even for the slender needle.
  EXPECT_GT(std::abs(d.segment<3>(tip).dot(t) - bending), 1e3 * 1e-8 * (bending + shear));
  // Axial tip force.
  f.setZero();
  f.segment<3>(tip) = P * axis;
  d = cantilever_linear_solve(beams, rest, f);
  EXPECT_NEAR(d.segment<3>(tip).dot(axis), P * L / (E * A), 1e-8 * P * L / (E * A));
  // Torsional tip moment.
  f.setZero();
  const double T = P * L;
  f.segment<3>(tip + 3) = T * axis;
  d = cantilever_linear_solve(beams, rest, f);
  EXPECT_NEAR(d.segment<3>(tip + 3).dot(axis), T * L / (G * J), 1e-8 * T * L / (G * J));
  EXPECT_LT(d.segment<3>(tip).norm(), 1e-8 * T * L / (G * J) * L);
}

TEST(CorotationalBeams, CantileverNeedleOneElement) {
  check_cantilever({0.15, 1, NeedleParameters{}.section}, Vec3::UnitX(), Vec3::UnitY());
}

TEST(CorotationalBeams, CantileverNeedleThirteenElementsRandomDirection) {
  SEEDED_RNG(rng);
  check_cantilever({0.15, 13, NeedleParameters{}.section}, random_unit(rng), random_unit(rng));
}

TEST(CorotationalBeams, CantileverStubbyBeamShearMatters) {
  SEEDED_RNG(rng);
  const BeamSection stubby{200e9, 0.3, 0.02, 7850};
  const double L = 0.1;  // L/r = 5
  const double shear_fraction = 1.0 / (1.0 + (L * L * L / (3 * stubby.young_modulus * stubby.second_moment())) /
                                                 (L / (stubby.shear_coefficient() * stubby.shear_modulus() * stubby.area())));
  EXPECT_GT(shear_fraction, 0.05);
  check_cantilever({L, 1, stubby}, Vec3::UnitX(), Vec3::UnitZ());
  check_cantilever({L, 13, stubby}, random_unit(rng), random_unit(rng));
}

// ---------------------------------------------------------------------------------------------
// Large rotation: a world-frame tip moment M = 2πEI/L rolls the cantilever into a full circle.

TEST(CorotationalBeams, TipMomentRollsCantileverIntoCircle) {
  NeedleParameters p;
  p.edges = 24;
  const ObjectState rest = straight_needle_state(Vec3::Zero(), Vec3::UnitX(), p);
  const CorotationalBeams beams = needle_beams(rest, p, BeamTangent::consistent);
  const double L = p.length, EI = p.section.young_modulus * p.section.second_moment();
  const Index tip = 6 * p.edges, n = rest.dof_count() - 6;
  const double m_full = 2 * pi * EI / L;
  ObjectState s = rest;
  const int steps = 20;
  int total_iterations = 0;
  for (int step = 1; step <= steps; ++step) {
    VectorX f_ext = VectorX::Zero(s.dof_count());
    f_ext(tip + 5) = m_full * step / steps;  // world moment about z: bending in the x–y plane
    bool converged = false;
    for (int it = 0; it < 25 && !converged; ++it, ++total_iterations) {
      const VectorX r = (force(beams, s) + f_ext).tail(n);
      if (r.norm() < 1e-9 * m_full / L) {
        converged = true;
        break;
      }
      const MatrixX K = dense_stiffness(beams, s).bottomRightCorner(n, n);
      VectorX dx = VectorX::Zero(s.dof_count());
      dx.tail(n) = K.partialPivLu().solve(r);
      apply_increment(s, dx);
    }
    ASSERT_TRUE(converged) << "load step " << step;
    if (step == steps / 2) {
      // Half moment: a half circle of radius L/π, tip at (0, 2L/π).
      const Vec3 tip_pos = s.positions.row(p.edges).transpose();
      EXPECT_LT((tip_pos - Vec3(0, 2 * L / pi, 0)).norm(), 0.01 * L) << tip_pos.transpose();
    }
  }
  EXPECT_LE(total_iterations, 8 * steps) << "Newton with the consistent tangent converges fast (~5 solves per step)";
  const Vec3 tip_pos = s.positions.row(p.edges).transpose();
  EXPECT_LT(tip_pos.norm(), 0.01 * L) << "tip " << tip_pos.transpose();
  // The tip frame has turned by 2π: back to the identity.
  EXPECT_LT(quaternion_to_rotation_vector(s.orientations.back()).norm(), 1e-3);
  // Every node lies on the circle of radius L/(2π) centred at (0, L/2π, 0) within 1 % of L.
  const Vec3 centre(0, L / (2 * pi), 0);
  for (Index i = 0; i < s.node_count(); ++i)
    EXPECT_NEAR((s.positions.row(i).transpose() - centre).norm(), L / (2 * pi), 0.01 * L) << "node " << i;
}

// ---------------------------------------------------------------------------------------------

TEST(CorotationalBeams, LumpedMass) {
  NeedleParameters p;
  const ObjectState rest = straight_needle_state(Vec3::Zero(), Vec3(1, 2, 3), p);
  const CorotationalBeams beams = needle_beams(rest, p);
  VectorX m = VectorX::Zero(rest.dof_count());
  beams.add_lumped_mass(m);
  const double total = p.section.density * p.section.area() * p.length;
  for (int c = 0; c < 3; ++c) {
    double sum = 0.0;
    for (Index i = 0; i < rest.node_count(); ++i) sum += m(6 * i + c);
    EXPECT_NEAR(sum, total, 1e-12 * total);
  }
  const double l = p.length / p.edges;
  const double rot = p.section.density * (p.section.area() * l * l * l / 78.0 + 0.5 * p.section.polar_moment() * l);
  EXPECT_NEAR(m(3), rot, 1e-12 * rot);
  EXPECT_NEAR(m(6 + 4), 2 * rot, 1e-12 * rot);
  EXPECT_GT(m.minCoeff(), 0.0);
}

TEST(Needle, StraightStateAndChain) {
  SEEDED_RNG(rng);
  NeedleParameters p;
  for (int trial = 0; trial < 4; ++trial) {
    const Vec3 dir = trial == 0 ? Vec3(-2, 0, 0) : trial == 1 ? Vec3(0, 0, 5) : random_unit(rng);
    const Vec3 base(0.01, 0.02, 0.03);
    const ObjectState s = straight_needle_state(base, dir, p);
    ASSERT_EQ(s.node_count(), p.edges + 1);
    ASSERT_EQ(s.dof_count(), 6 * (p.edges + 1));
    EXPECT_EQ(s.velocity.size(), s.dof_count());
    for (Index i = 0; i < s.node_count(); ++i) {
      const Vec3 expected = base + dir.normalized() * (p.length * i / p.edges);
      EXPECT_LT((s.positions.row(i).transpose() - expected).norm(), 1e-15) << "node " << i;
      const Vec3 x_axis = s.orientations[static_cast<std::size_t>(i)].toRotationMatrix().col(0);
      EXPECT_LT((x_axis - dir.normalized()).norm(), 1e-12) << "dir " << dir.transpose();
    }
    const CorotationalBeams beams = needle_beams(s, p);
    EXPECT_EQ(beams.element_count(), p.edges);
    EXPECT_NEAR(beams.rest_length(0), p.length / p.edges, 1e-15);
    EXPECT_LT(beams.potential_energy(s), 1e-24 * p.section.young_modulus * p.section.area() * p.length);
  }
  const Edges e = chain_edges(3);
  ASSERT_EQ(e.rows(), 3);
  EXPECT_EQ(e(2, 0), 2);
  EXPECT_EQ(e(2, 1), 3);
}

TEST(CorotationalBeams, BadInputThrowsNamingTheElement) {
  NeedleParameters p;
  p.edges = 3;
  ObjectState s = straight_needle_state(Vec3::Zero(), Vec3::UnitX(), p);
  s.positions.row(2) = s.positions.row(1);  // element 1 has zero length
  try {
    CorotationalBeams beams(s, chain_edges(3), p.section);
    FAIL() << "expected InputError";
  } catch (const InputError& e) {
    EXPECT_EQ(e.where(), "element 1");
    EXPECT_NE(std::string(e.what()).find("rest length"), std::string::npos) << e.what();
  }
  const ObjectState ok = straight_needle_state(Vec3::Zero(), Vec3::UnitX(), p);
  Edges bad = chain_edges(3);
  bad(2, 1) = 7;
  EXPECT_THROW(CorotationalBeams(ok, bad, p.section), InputError);
  bad(2, 1) = 2;
  EXPECT_THROW(CorotationalBeams(ok, bad, p.section), InputError);  // repeated node
  EXPECT_THROW(timoshenko_local_stiffness(0.0, p.section), InputError);
  EXPECT_THROW(timoshenko_local_stiffness(0.1, BeamSection{200e9, 0.5, 1e-3, 7850}), InputError);
  EXPECT_THROW(validate(BeamSection{-1.0, 0.3, 1e-3, 7850}), InputError);
  EXPECT_THROW(validate(BeamSection{1.0, 0.3, 0.0, 7850}), InputError);
  EXPECT_THROW(validate(BeamSection{1.0, 0.3, 1e-3, std::nan("")}), InputError);
  EXPECT_THROW(chain_edges(0), InputError);
  EXPECT_THROW(straight_needle_state(Vec3::Zero(), Vec3::Zero(), p), InputError);
  NeedleParameters q;
  q.length = -1.0;
  EXPECT_THROW(straight_needle_state(Vec3::Zero(), Vec3::UnitX(), q), InputError);
  ObjectState short_orient = ok;
  short_orient.orientations.pop_back();
  EXPECT_THROW(CorotationalBeams(short_orient, chain_edges(3), p.section), InputError);
}

}  // namespace
}  // namespace isoneedle
