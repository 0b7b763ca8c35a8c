// Tests of the corotational linear tetrahedra (core/include/isoneedle/core/corotational_tetrahedra.hpp):
// force vs energy, stiffness vs finite differences, symmetry, rigid-motion invariance, patch test,
// cantilever convergence to Timoshenko, bad input, lumped mass, von Mises, no allocation.
#include "isoneedle/core/corotational_tetrahedra.hpp"

#include <gtest/gtest.h>

#include <Eigen/SVD>

#include <Eigen/Eigenvalues>
#include <Eigen/SparseCholesky>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <new>
#include <numbers>
#include <random>

#include "isoneedle/core/error.hpp"
#include "support/seeded.hpp"

// ---- allocation counter (operator new replacement) for the hot-path test --------------------
namespace {
thread_local bool g_count_allocations = false;
thread_local long g_allocations = 0;
void* counted_alloc(std::size_t n) {
  if (g_count_allocations) ++g_allocations;
  if (void* p = std::malloc(n == 0 ? 1 : n)) return p;
  throw std::bad_alloc();
}
void* counted_aligned_alloc(std::size_t n, std::align_val_t al) {
  if (g_count_allocations) ++g_allocations;
  const std::size_t a = static_cast<std::size_t>(al);
  if (void* p = std::aligned_alloc(a, (n + a - 1) / a * a == 0 ? a : (n + a - 1) / a * a)) return p;
  throw std::bad_alloc();
}
}  // namespace
void* operator new(std::size_t n) { return counted_alloc(n); }
void* operator new[](std::size_t n) { return counted_alloc(n); }
void* operator new(std::size_t n, std::align_val_t a) { return counted_aligned_alloc(n, a); }
void* operator new[](std::size_t n, std::align_val_t a) { return counted_aligned_alloc(n, a); }
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }
void operator delete(void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete(void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }

namespace isoneedle {
namespace {

constexpr double kPi = std::numbers::pi;
const TetrahedronMaterial kMaterial{5.0e4, 0.3, 1000.0};

struct TetMesh {
  Positions X;
  Tetrahedra T;
  double scale;  // characteristic length, m
};

/// Structured block of nx×ny×nz cubes over [0,lx]×[0,ly]×[0,lz], each cube split into 6 tets
/// around its main diagonal (Kuhn/Freudenthal split: conforming across cubes).
TetMesh block_mesh(int nx, int ny, int nz, double lx, double ly, double lz) {
  TetMesh m;
  const auto id = [&](int i, int j, int k) { return i + (nx + 1) * (j + (ny + 1) * k); };
  m.X.resize((nx + 1) * (ny + 1) * (nz + 1), 3);
  for (int k = 0; k <= nz; ++k)
    for (int j = 0; j <= ny; ++j)
      for (int i = 0; i <= nx; ++i) m.X.row(id(i, j, k)) << lx * i / nx, ly * j / ny, lz * k / nz;
  m.T.resize(6 * nx * ny * nz, 4);
  const std::array<std::array<int, 3>, 6> perms{{{0, 1, 2}, {0, 2, 1}, {1, 0, 2}, {1, 2, 0}, {2, 0, 1}, {2, 1, 0}}};
  int t = 0;
  for (int k = 0; k < nz; ++k)
    for (int j = 0; j < ny; ++j)
      for (int i = 0; i < nx; ++i)
        for (const auto& p : perms) {
          std::array<int, 3> c{i, j, k};
          std::array<int, 4> v{};
          v[0] = id(c[0], c[1], c[2]);
          for (int s = 0; s < 3; ++s) {
            ++c[static_cast<std::size_t>(p[static_cast<std::size_t>(s)])];
            v[static_cast<std::size_t>(s + 1)] = id(c[0], c[1], c[2]);
          }
          Mat3 D;
          for (int s = 1; s < 4; ++s) D.col(s - 1) = (m.X.row(v[static_cast<std::size_t>(s)]) - m.X.row(v[0])).transpose();
          if (D.determinant() < 0) std::swap(v[2], v[3]);
          m.T.row(t++) << v[0], v[1], v[2], v[3];
        }
  m.scale = std::max({lx, ly, lz});
  return m;
}

/// One well-shaped random tetrahedron of size ~`scale`, placed away from the origin.
TetMesh random_tet(std::mt19937& rng, double scale) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  TetMesh m;
  m.X.resize(4, 3);
  m.X << 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1;
  const Vec3 offset(u(rng), u(rng), u(rng));
  for (int a = 0; a < 4; ++a)
    for (int i = 0; i < 3; ++i) m.X(a, i) = scale * (m.X(a, i) + 0.2 * u(rng)) + 0.5 * offset(i);
  m.T.resize(1, 4);
  m.T << 0, 1, 2, 3;
  m.scale = scale;
  return m;
}

Mat3 random_rotation(std::mt19937& rng, double max_angle = kPi) {
  std::normal_distribution<double> n(0.0, 1.0);
  std::uniform_real_distribution<double> u(0.0, max_angle);
  const Vec3 axis = Vec3(n(rng), n(rng), n(rng)).normalized();
  return Eigen::AngleAxisd(u(rng), axis).toRotationMatrix();
}

/// x = Q (I + G) X + t + noise: G random of size `strain`, per-node noise of size `noise`·scale.
ObjectState deformed(const TetMesh& m, std::mt19937& rng, double strain, double noise, const Mat3& Q) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  Mat3 G;
  for (int i = 0; i < 9; ++i) G(i) = strain * u(rng);
  const Vec3 t(u(rng), u(rng), u(rng));
  ObjectState s;
  s.positions.resize(m.X.rows(), 3);
  for (Index a = 0; a < m.X.rows(); ++a) {
    const Vec3 X = m.X.row(a).transpose();
    const Vec3 d(u(rng), u(rng), u(rng));
    s.positions.row(a) = (Q * ((Mat3::Identity() + G) * X + noise * m.scale * d) + 0.1 * t).transpose();
  }
  return s;
}

ObjectState rest_state(const TetMesh& m) {
  ObjectState s;
  s.positions = m.X;
  return s;
}

VectorX force(const CorotationalTetrahedra& ff, const ObjectState& s) {
  VectorX f = VectorX::Zero(s.dof_count());
  ff.add_force(s, f);
  return f;
}

MatrixX dense_stiffness(const CorotationalTetrahedra& ff, const ObjectState& s) {
  Triplets trip;
  ff.add_stiffness(s, 1.0, trip);
  MatrixX K = MatrixX::Zero(s.dof_count(), s.dof_count());
  for (const auto& t : trip) K(t.row(), t.col()) += t.value();
  return K;
}

SparseMatrix sparse_stiffness(const CorotationalTetrahedra& ff, const ObjectState& s) {
  Triplets trip;
  ff.add_stiffness(s, 1.0, trip);
  SparseMatrix K(s.dof_count(), s.dof_count());
  K.setFromTriplets(trip.begin(), trip.end());
  return K;
}

ObjectState displaced(const ObjectState& s, const VectorX& dx) {
  ObjectState r = s;
  for (Index a = 0; a < r.node_count(); ++a) r.positions.row(a) += dx.segment<3>(3 * a).transpose();
  return r;
}

/// Central finite differences of −f: column j = −(f(x + h e_j) − f(x − h e_j)) / 2h.
MatrixX fd_stiffness(const CorotationalTetrahedra& ff, const ObjectState& s, double h) {
  const Index n = s.dof_count();
  MatrixX K(n, n);
  for (Index j = 0; j < n; ++j) {
    VectorX e = VectorX::Zero(n);
    e(j) = h;
    K.col(j) = -(force(ff, displaced(s, e)) - force(ff, displaced(s, -e))) / (2.0 * h);
  }
  return K;
}

std::vector<TetMesh> test_meshes(std::mt19937& rng) {
  std::vector<TetMesh> meshes;
  for (int i = 0; i < 6; ++i) meshes.push_back(random_tet(rng, 0.02 * (1 + i)));
  meshes.push_back(block_mesh(2, 2, 2, 0.04, 0.03, 0.05));
  return meshes;
}

// ---- force vs energy ------------------------------------------------------------------------

TEST(CorotationalTetrahedra, ForceIsMinusEnergyGradient) {
  SEEDED_RNG(rng);
  std::normal_distribution<double> n(0.0, 1.0);
  for (const TetMesh& m : test_meshes(rng)) {
    const CorotationalTetrahedra ff(m.X, m.T, kMaterial);
    for (const double strain : {0.05, 0.3}) {
      for (const double max_angle : {0.0, 1.0, kPi}) {
        const ObjectState s = deformed(m, rng, strain, 0.1 * strain, random_rotation(rng, max_angle));
        const VectorX f = force(ff, s);
        VectorX d(s.dof_count());
        for (Index i = 0; i < d.size(); ++i) d(i) = n(rng);
        d.normalize();
        const double eps = 1e-6 * m.scale;
        const double dE = (ff.potential_energy(displaced(s, eps * d)) - ff.potential_energy(displaced(s, -eps * d))) /
                          (2.0 * eps);
        SCOPED_TRACE("strain " + std::to_string(strain) + " angle " + std::to_string(max_angle));
        EXPECT_GT(ff.potential_energy(s), 0.0);
        EXPECT_NEAR(dE, -f.dot(d), 1e-6 * f.norm());
      }
    }
  }
}

TEST(CorotationalTetrahedra, InvertedStateHasProperRotationAndConsistentForce) {
  SEEDED_RNG(rng);
  std::normal_distribution<double> n(0.0, 1.0);
  for (int trial = 0; trial < 10; ++trial) {
    const TetMesh m = random_tet(rng, 0.03);
    const CorotationalTetrahedra ff(m.X, m.T, kMaterial, TetrahedronTangent::exact);
    ObjectState s = deformed(m, rng, 0.05, 0.0, random_rotation(rng));
    // Push node 3 through the face (0,1,2) to 40 % of its height on the other side: det F < 0.
    const Vec3 x0 = s.positions.row(0).transpose();
    const Vec3 normal = (s.positions.row(1) - s.positions.row(0)).cross(s.positions.row(2) - s.positions.row(0)).normalized();
    const double height = normal.dot(s.positions.row(3).transpose() - x0);
    s.positions.row(3) -= 1.4 * height * normal.transpose();
    const Mat3 R = ff.element_rotations(s)[0];
    EXPECT_NEAR(R.determinant(), 1.0, 1e-12);
    EXPECT_LE((R.transpose() * R - Mat3::Identity()).norm(), 1e-12);
    const VectorX f = force(ff, s);
    VectorX d(12);
    for (Index i = 0; i < 12; ++i) d(i) = n(rng);
    d.normalize();
    const double eps = 1e-6 * m.scale;
    const double dE =
        (ff.potential_energy(displaced(s, eps * d)) - ff.potential_energy(displaced(s, -eps * d))) / (2.0 * eps);
    EXPECT_NEAR(dE, -f.dot(d), 1e-6 * f.norm());
    const MatrixX K = dense_stiffness(ff, s);
    EXPECT_LE((K - fd_stiffness(ff, s, 1e-6 * m.scale)).norm(), 1e-6 * K.norm());
  }
}

// ---- stiffness --------------------------------------------------------------------------------

TEST(CorotationalTetrahedra, ExactTangentMatchesFiniteDifferencesOfForce) {
  SEEDED_RNG(rng);
  for (const TetMesh& m : test_meshes(rng)) {
    const CorotationalTetrahedra ff(m.X, m.T, kMaterial, TetrahedronTangent::exact);
    for (const double strain : {0.05, 0.3}) {
      const ObjectState s = deformed(m, rng, strain, 0.1 * strain, random_rotation(rng));
      const MatrixX K = dense_stiffness(ff, s);
      const MatrixX Kfd = fd_stiffness(ff, s, 1e-6 * m.scale);
      SCOPED_TRACE("strain " + std::to_string(strain));
      EXPECT_LE((K - Kfd).norm(), 1e-6 * K.norm());
      // The corotational approximation must differ at this strain, else the test proves nothing.
      CorotationalTetrahedra cr(m.X, m.T, kMaterial);
      EXPECT_GT((dense_stiffness(cr, s) - Kfd).norm(), 1e-4 * K.norm());
    }
  }
}

TEST(CorotationalTetrahedra, CorotationalTangentEqualsExactAtZeroStrainAndIsCloseForSmallStrain) {
  SEEDED_RNG(rng);
  for (const TetMesh& m : test_meshes(rng)) {
    CorotationalTetrahedra ff(m.X, m.T, kMaterial);
    for (const double max_angle : {0.5, kPi}) {
      const ObjectState s = deformed(m, rng, 0.0, 0.0, random_rotation(rng, max_angle));
      const MatrixX Kc = dense_stiffness(ff, s);
      ff.set_tangent(TetrahedronTangent::exact);
      const MatrixX Ke = dense_stiffness(ff, s);
      ff.set_tangent(TetrahedronTangent::corotational);
      EXPECT_LE((Kc - Ke).norm(), 1e-10 * Kc.norm());
    }
    for (const double strain : {1e-4, 1e-3}) {
      const ObjectState s = deformed(m, rng, strain, 0.1 * strain, random_rotation(rng));
      const MatrixX Kc = dense_stiffness(ff, s);
      ff.set_tangent(TetrahedronTangent::exact);
      const MatrixX Ke = dense_stiffness(ff, s);
      ff.set_tangent(TetrahedronTangent::corotational);
      SCOPED_TRACE("strain " + std::to_string(strain));
      EXPECT_LE((Kc - Ke).norm(), 20.0 * strain * Kc.norm());
    }
  }
}

TEST(CorotationalTetrahedra, BothTangentsAreSymmetric) {
  SEEDED_RNG(rng);
  for (const TetMesh& m : test_meshes(rng)) {
    for (const auto mode : {TetrahedronTangent::corotational, TetrahedronTangent::exact}) {
      const CorotationalTetrahedra ff(m.X, m.T, kMaterial, mode);
      const ObjectState s = deformed(m, rng, 0.3, 0.03, random_rotation(rng));
      const MatrixX K = dense_stiffness(ff, s);
      EXPECT_LE((K - K.transpose()).norm(), 1e-12 * K.norm());
    }
  }
}

// polar_rotation (Newton fast path for det F > 0, SVD otherwise) against an SVD reference, over
// rotations, stretches up to 1e4 : 1, near-singular and inverted F.
TEST(PolarRotation, MatchesTheSvdPolarFactorForAllDeformations) {
  SEEDED_RNG(rng);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::uniform_real_distribution<double> log_stretch(-2.0, 2.0);
  int inverted = 0;
  for (int trial = 0; trial < 2000; ++trial) {
    const Mat3 Q = random_rotation(rng), P = random_rotation(rng);
    Vec3 sigma(std::pow(10.0, log_stretch(rng)), std::pow(10.0, log_stretch(rng)), std::pow(10.0, log_stretch(rng)));
    if (trial % 10 == 0) sigma[2] *= 1e-6;  // nearly flat element
    if (trial % 7 == 0) sigma[1] = -sigma[1];  // inverted element (det F < 0)
    Mat3 F = Q * sigma.asDiagonal() * P.transpose();
    if (trial % 3 == 0)
      for (int i = 0; i < 9; ++i) F(i) += 1e-3 * u(rng);  // not an exact product
    inverted += F.determinant() < 0.0;
    Mat3 S;
    const Mat3 R = polar_rotation(F, &S);
    SCOPED_TRACE(trial);
    EXPECT_LE((R.transpose() * R - Mat3::Identity()).norm(), 1e-13);
    EXPECT_NEAR(R.determinant(), 1.0, 1e-13);
    EXPECT_LE((R * S - F).norm(), 1e-13 * F.norm());
    EXPECT_LE((S - S.transpose()).norm(), 1e-10 * F.norm());
    const Eigen::JacobiSVD<Mat3> svd(F, Eigen::ComputeFullU | Eigen::ComputeFullV);
    Mat3 U = svd.matrixU();
    if ((U * svd.matrixV().transpose()).determinant() < 0.0) U.col(2) = -U.col(2);
    const Vec3 s_values = svd.singularValues();
    // The polar factor is unique when the two smallest singular values (det F > 0: all) are distinct from 0.
    if (s_values[2] > 1e-9 * s_values[0]) { EXPECT_LE((R - U * svd.matrixV().transpose()).norm(), 1e-9); }
  }
  EXPECT_GT(inverted, 100);
}

// The one-pass assembly (one polar decomposition per element) must be the two calls, bit for bit.
TEST(CorotationalTetrahedra, ForceAndStiffnessInOnePassEqualTheTwoCallsExactly) {
  SEEDED_RNG(rng);
  for (const TetMesh& m : test_meshes(rng)) {
    for (const auto mode : {TetrahedronTangent::corotational, TetrahedronTangent::exact}) {
      const CorotationalTetrahedra ff(m.X, m.T, kMaterial, mode);
      const ObjectState s = deformed(m, rng, 0.3, 0.03, random_rotation(rng));
      VectorX f_both = VectorX::Constant(s.dof_count(), 0.25);  // accumulates into what is there
      Triplets K_both;
      ff.add_force_and_stiffness(s, 1.7, f_both, K_both);
      VectorX f = VectorX::Constant(s.dof_count(), 0.25);
      ff.add_force(s, f);
      Triplets K;
      ff.add_stiffness(s, 1.7, K);
      EXPECT_EQ(f_both, f);
      ASSERT_EQ(K_both.size(), K.size());
      for (std::size_t k = 0; k < K.size(); ++k) {
        ASSERT_EQ(K_both[k].row(), K[k].row());
        ASSERT_EQ(K_both[k].col(), K[k].col());
        ASSERT_EQ(K_both[k].value(), K[k].value()) << "triplet " << k;
      }
    }
  }
}

TEST(CorotationalTetrahedra, CorotationalTangentIsPsdWithSixRigidModes) {
  SEEDED_RNG(rng);
  for (int trial = 0; trial < 10; ++trial) {
    const TetMesh m = random_tet(rng, 0.05);
    const CorotationalTetrahedra ff(m.X, m.T, kMaterial);
    const ObjectState s = deformed(m, rng, 0.3, 0.03, random_rotation(rng));
    const MatrixX K = dense_stiffness(ff, s);
    const Eigen::SelfAdjointEigenSolver<MatrixX> eig(K);
    const VectorX& l = eig.eigenvalues();  // increasing
    const double lmax = l(11);
    for (int i = 0; i < 6; ++i) EXPECT_LE(std::abs(l(i)), 1e-10 * lmax) << "eigenvalue " << i;
    EXPECT_GT(l(6), 1e-4 * lmax);
  }
}

TEST(CorotationalTetrahedra, StiffnessTripletOrderDependsOnlyOnTopologyAndDoesNotAllocate) {
  SEEDED_RNG(rng);
  const TetMesh m = block_mesh(2, 2, 2, 0.04, 0.03, 0.05);
  for (const auto mode : {TetrahedronTangent::corotational, TetrahedronTangent::exact}) {
    const CorotationalTetrahedra ff(m.X, m.T, kMaterial, mode);
    const ObjectState s1 = deformed(m, rng, 0.2, 0.02, random_rotation(rng));
    const ObjectState s2 = deformed(m, rng, 0.1, 0.05, random_rotation(rng));
    Triplets t1;
    Triplets t2;
    const std::size_t count = 144 * static_cast<std::size_t>(m.T.rows());
    t1.reserve(count);
    t2.reserve(count);
    VectorX f = VectorX::Zero(s1.dof_count());
    g_allocations = 0;
    g_count_allocations = true;
    ff.add_stiffness(s1, 2.0, t1);
    ff.add_force(s1, f);
    const double energy = ff.potential_energy(s1);
    g_count_allocations = false;
    EXPECT_EQ(g_allocations, 0);
    EXPECT_GT(energy, 0.0);
    ff.add_stiffness(s2, 1.0, t2);
    ASSERT_EQ(t1.size(), count);
    ASSERT_EQ(t2.size(), count);
    for (std::size_t i = 0; i < count; ++i) {
      ASSERT_EQ(t1[i].row(), t2[i].row());
      ASSERT_EQ(t1[i].col(), t2[i].col());
    }
    // scale multiplies every entry
    Triplets t3;
    ff.add_stiffness(s1, 1.0, t3);
    for (std::size_t i = 0; i < count; ++i) EXPECT_DOUBLE_EQ(t1[i].value(), 2.0 * t3[i].value());
  }
}

// ---- rigid motion -----------------------------------------------------------------------------

TEST(CorotationalTetrahedra, RigidMotionGivesZeroForceZeroEnergyAndZeroWork) {
  SEEDED_RNG(rng);
  std::normal_distribution<double> n(0.0, 1.0);
  for (const TetMesh& m : test_meshes(rng)) {
    const CorotationalTetrahedra ff(m.X, m.T, kMaterial);
    const double E = kMaterial.young_modulus;
    std::vector<Mat3> rotations;
    for (const double angle : {0.0, 0.3, 1.5, 2.5, 3.1, kPi, kPi}) {
      rotations.push_back(Eigen::AngleAxisd(angle, Vec3(n(rng), n(rng), n(rng)).normalized()).toRotationMatrix());
    }
    rotations.push_back(Eigen::AngleAxisd(kPi, Vec3::UnitZ()).toRotationMatrix());
    rotations.push_back(Eigen::AngleAxisd(kPi, Vec3(1, 1, 0).normalized()).toRotationMatrix());
    for (const Mat3& Q : rotations) {
      const Vec3 t(n(rng), n(rng), n(rng));
      ObjectState s;
      s.positions = ((m.X * Q.transpose()).rowwise() + t.transpose()).eval();
      EXPECT_LE(force(ff, s).cwiseAbs().maxCoeff(), 1e-9 * E * m.scale * m.scale);
      EXPECT_LE(std::abs(ff.potential_energy(s)), 1e-12 * E * std::pow(m.scale, 3));
      for (const Mat3& R : ff.element_rotations(s)) {
        EXPECT_NEAR(R.determinant(), 1.0, 1e-12);
        EXPECT_LE((R - Q).norm(), 1e-9);
      }
      EXPECT_LE(ff.element_von_mises(s).maxCoeff(), 1e-9 * E);
    }
    // Work W = ∫ f·dx along x(θ) = Q(θ)X + θt, θ ∈ [0, π] (trapezoid): zero for a rigid path.
    const Vec3 axis = Vec3(n(rng), n(rng), n(rng)).normalized();
    const Vec3 t(n(rng), n(rng), n(rng));
    double work = 0.0;
    const int steps = 64;
    ObjectState prev;
    prev.positions = m.X;
    VectorX f_prev = force(ff, prev);
    for (int k = 1; k <= steps; ++k) {
      const double theta = kPi * k / steps;
      ObjectState cur;
      cur.positions = ((m.X * Eigen::AngleAxisd(theta, axis).toRotationMatrix().transpose()).rowwise() +
                       (theta * m.scale * t).transpose()).eval();
      const VectorX f_cur = force(ff, cur);
      const Positions dx = cur.positions - prev.positions;
      for (Index a = 0; a < dx.rows(); ++a)
        work += 0.5 * (f_prev.segment<3>(3 * a) + f_cur.segment<3>(3 * a)).dot(dx.row(a).transpose());
      prev = cur;
      f_prev = f_cur;
    }
    EXPECT_LE(std::abs(work), 1e-9 * E * std::pow(m.scale, 3));
  }
}

// ---- patch tests ------------------------------------------------------------------------------

bool on_boundary(const Eigen::RowVector3d& X, double lx, double ly, double lz) {
  const double tol = 1e-12;
  return X.x() < tol || X.y() < tol || X.z() < tol || X.x() > lx - tol || X.y() > ly - tol || X.z() > lz - tol;
}

TEST(CorotationalTetrahedra, LinearPatchTestReproducesAffineField) {
  SEEDED_RNG(rng);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  const double lx = 0.03, ly = 0.04, lz = 0.05;
  const TetMesh m = block_mesh(3, 4, 3, lx, ly, lz);
  const CorotationalTetrahedra ff(m.X, m.T, kMaterial);
  const SparseMatrix K = sparse_stiffness(ff, rest_state(m));
  Mat3 G;
  for (int i = 0; i < 9; ++i) G(i) = 1e-3 * u(rng);
  const Vec3 c = 1e-3 * Vec3(u(rng), u(rng), u(rng));
  const Index n = K.rows();
  std::vector<Index> free_dofs;
  VectorX u_exact(n);
  VectorX u_b = VectorX::Zero(n);
  for (Index a = 0; a < m.X.rows(); ++a) {
    u_exact.segment<3>(3 * a) = G * m.X.row(a).transpose() + c;
    if (on_boundary(m.X.row(a), lx, ly, lz))
      u_b.segment<3>(3 * a) = u_exact.segment<3>(3 * a);
    else
      for (int i = 0; i < 3; ++i) free_dofs.push_back(3 * a + i);
  }
  ASSERT_GT(free_dofs.size(), 3u * 5u);
  // K_II u_I = −K_IB u_B
  const VectorX rhs_full = -(K * u_b);
  const Index nf = static_cast<Index>(free_dofs.size());
  std::vector<Index> slot(static_cast<std::size_t>(n), -1);
  for (Index i = 0; i < nf; ++i) slot[static_cast<std::size_t>(free_dofs[static_cast<std::size_t>(i)])] = i;
  Triplets kii;
  for (int col = 0; col < K.outerSize(); ++col)
    for (SparseMatrix::InnerIterator it(K, col); it; ++it) {
      const Index r = slot[static_cast<std::size_t>(it.row())], cc = slot[static_cast<std::size_t>(it.col())];
      if (r >= 0 && cc >= 0) kii.emplace_back(static_cast<int>(r), static_cast<int>(cc), it.value());
    }
  SparseMatrix Kii(nf, nf);
  Kii.setFromTriplets(kii.begin(), kii.end());
  VectorX rhs(nf);
  for (Index i = 0; i < nf; ++i) rhs(i) = rhs_full(free_dofs[static_cast<std::size_t>(i)]);
  const Eigen::SimplicialLDLT<SparseMatrix> ldlt(Kii);
  ASSERT_EQ(ldlt.info(), Eigen::Success);
  const VectorX u_i = ldlt.solve(rhs);
  double err = 0.0;
  for (Index i = 0; i < nf; ++i) err = std::max(err, std::abs(u_i(i) - u_exact(free_dofs[static_cast<std::size_t>(i)])));
  EXPECT_LE(err, 1e-10 * u_exact.cwiseAbs().maxCoeff());
}

TEST(CorotationalTetrahedra, LargeAffineDeformationGivesZeroInteriorForceAndUniformStress) {
  SEEDED_RNG(rng);
  const double lx = 0.03, ly = 0.04, lz = 0.05;
  const TetMesh m = block_mesh(3, 3, 3, lx, ly, lz);
  const CorotationalTetrahedra ff(m.X, m.T, kMaterial);
  const ObjectState s = deformed(m, rng, 0.3, 0.0, random_rotation(rng));
  const VectorX f = force(ff, s);
  double interior = 0.0, boundary = 0.0;
  for (Index a = 0; a < m.X.rows(); ++a) {
    double& worst = on_boundary(m.X.row(a), lx, ly, lz) ? boundary : interior;
    worst = std::max(worst, f.segment<3>(3 * a).norm());
  }
  EXPECT_GT(boundary, 1e-3 * kMaterial.young_modulus * m.scale * m.scale);
  EXPECT_LE(interior, 1e-10 * boundary);
  const VectorX vm = ff.element_von_mises(s);
  EXPECT_LE(vm.maxCoeff() - vm.minCoeff(), 1e-10 * vm.maxCoeff());
}

// ---- stress -----------------------------------------------------------------------------------

TEST(CorotationalTetrahedra, VonMisesOfUniaxialStretchUnderRotation) {
  SEEDED_RNG(rng);
  const TetMesh m = block_mesh(1, 1, 1, 0.02, 0.02, 0.02);
  const CorotationalTetrahedra ff(m.X, m.T, kMaterial);
  const double eps = 1e-2;
  const Mat3 Q = random_rotation(rng);
  ObjectState s;
  s.positions = m.X;
  s.positions.col(0) *= 1.0 + eps;
  s.positions = (s.positions * Q.transpose()).eval();
  // ε = diag(ε, 0, 0): σxx = (λ+2μ)ε, σyy = σzz = λε → σ_vm = 2με.
  const double nu = kMaterial.poisson_ratio, E = kMaterial.young_modulus;
  const double mu = E / (2 * (1 + nu)), lambda = E * nu / ((1 + nu) * (1 - 2 * nu));
  for (Index e = 0; e < m.T.rows(); ++e) {
    const Mat3 sigma = ff.element_stress(s, e);
    EXPECT_NEAR(sigma(0, 0), (lambda + 2 * mu) * eps, 1e-9 * E);
    EXPECT_NEAR(sigma(1, 1), lambda * eps, 1e-9 * E);
    EXPECT_NEAR(sigma(0, 1), 0.0, 1e-9 * E);
  }
  const VectorX vm = ff.element_von_mises(s);
  ASSERT_EQ(vm.size(), m.T.rows());
  for (Index e = 0; e < vm.size(); ++e) EXPECT_NEAR(vm(e), 2 * mu * eps, 1e-9 * E);
}

TEST(VonMisesStress, MatchesPrincipalStressFormula) {
  SEEDED_RNG(rng);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (int trial = 0; trial < 20; ++trial) {
    Mat3 A;
    for (int i = 0; i < 9; ++i) A(i) = 1e5 * u(rng);
    const Mat3 s = 0.5 * (A + A.transpose());
    const Vec3 p = Eigen::SelfAdjointEigenSolver<Mat3>(s).eigenvalues();
    const double ref = std::sqrt(0.5 * ((p(0) - p(1)) * (p(0) - p(1)) + (p(1) - p(2)) * (p(1) - p(2)) +
                                        (p(2) - p(0)) * (p(2) - p(0))));
    EXPECT_NEAR(von_mises_stress(s), ref, 1e-9 * ref);
  }
  EXPECT_NEAR(von_mises_stress(7.0 * Mat3::Identity()), 0.0, 1e-12);  // hydrostatic
  Mat3 shear = Mat3::Zero();
  shear(0, 2) = shear(2, 0) = 2.0;
  EXPECT_NEAR(von_mises_stress(shear), 2.0 * std::sqrt(3.0), 1e-12);
}

// ---- mass -------------------------------------------------------------------------------------

TEST(CorotationalTetrahedra, LumpedMassSumsToTotalMass) {
  const TetMesh m = block_mesh(2, 3, 2, 0.02, 0.03, 0.04);
  const CorotationalTetrahedra ff(m.X, m.T, kMaterial);
  VectorX mass = VectorX::Zero(3 * m.X.rows());
  ff.add_lumped_mass(mass);
  const double total = kMaterial.density * 0.02 * 0.03 * 0.04;
  EXPECT_NEAR(mass.sum(), 3.0 * total, 1e-12 * total);
  EXPECT_GT(mass.minCoeff(), 0.0);
  for (Index a = 0; a < m.X.rows(); ++a) {
    EXPECT_EQ(mass(3 * a), mass(3 * a + 1));
    EXPECT_EQ(mass(3 * a), mass(3 * a + 2));
  }
  // Corner (0,0,0) belongs to all 6 tets of its cube: 6 · ρ (V_cube/6) / 4.
  EXPECT_NEAR(mass(0), kMaterial.density * 0.01 * 0.01 * 0.02 / 4.0, 1e-12 * total);
}

// ---- cantilever -------------------------------------------------------------------------------

/// Tip deflection of a clamped tet cantilever (length L along x, square h×h section, n_len×n_sec×n_sec
/// cubes) under a tip load P along −y spread over the tip face (trapezoid weights), linear stiffness.
double cantilever_tip_deflection(int n_len, int n_sec, double L, double h, const TetrahedronMaterial& mat, double P) {
  const TetMesh m = block_mesh(n_len, n_sec, n_sec, L, h, h);
  const CorotationalTetrahedra ff(m.X, m.T, mat);
  const SparseMatrix K = sparse_stiffness(ff, rest_state(m));
  const Index nv = m.X.rows();
  // free DOFs: all nodes with x > 0
  std::vector<Index> slot(static_cast<std::size_t>(3 * nv), -1);
  Index nf = 0;
  for (Index a = 0; a < nv; ++a)
    if (m.X(a, 0) > 1e-12)
      for (int i = 0; i < 3; ++i) slot[static_cast<std::size_t>(3 * a + i)] = nf++;
  Triplets kff;
  for (int col = 0; col < K.outerSize(); ++col)
    for (SparseMatrix::InnerIterator it(K, col); it; ++it) {
      const Index r = slot[static_cast<std::size_t>(it.row())], c = slot[static_cast<std::size_t>(it.col())];
      if (r >= 0 && c >= 0) kff.emplace_back(static_cast<int>(r), static_cast<int>(c), it.value());
    }
  SparseMatrix Kff(nf, nf);
  Kff.setFromTriplets(kff.begin(), kff.end());
  VectorX load = VectorX::Zero(nf);
  std::vector<std::pair<Index, double>> tip;
  double wsum = 0.0;
  for (Index a = 0; a < nv; ++a) {
    if (m.X(a, 0) < L - 1e-12) continue;
    const bool ey = m.X(a, 1) < 1e-12 || m.X(a, 1) > h - 1e-12;
    const bool ez = m.X(a, 2) < 1e-12 || m.X(a, 2) > h - 1e-12;
    const double w = (ey ? 0.5 : 1.0) * (ez ? 0.5 : 1.0);
    tip.emplace_back(a, w);
    wsum += w;
  }
  for (const auto& [a, w] : tip) load(slot[static_cast<std::size_t>(3 * a + 1)]) = -P * w / wsum;
  const Eigen::SimplicialLDLT<SparseMatrix> ldlt(Kff);
  EXPECT_EQ(ldlt.info(), Eigen::Success);
  const VectorX u = ldlt.solve(load);
  double deflection = 0.0;
  for (const auto& [a, w] : tip) deflection += -u(slot[static_cast<std::size_t>(3 * a + 1)]) * w / wsum;
  return deflection;
}

TEST(CorotationalTetrahedra, CantileverConvergesToTimoshenko) {
  const double L = 1.0, h = 0.1, P = 1e-3;
  const TetrahedronMaterial mat{1e6, 0.0, 1000.0};
  const double I = h * h * h * h / 12.0, A = h * h, G = mat.young_modulus / 2.0;
  const double kappa = 10.0 * (1 + mat.poisson_ratio) / (12.0 + 11.0 * mat.poisson_ratio);  // Cowper, rectangle
  const double reference = P * L * L * L / (3 * mat.young_modulus * I) + P * L / (kappa * G * A);
  double previous_error = 1.0;
  for (const auto& [n_len, n_sec] : std::vector<std::pair<int, int>>{{20, 2}, {40, 4}, {60, 6}}) {
    const double delta = cantilever_tip_deflection(n_len, n_sec, L, h, mat, P);
    const double error = std::abs(delta - reference) / reference;
    std::printf("cantilever %dx%dx%d: tip deflection %.6e m, Timoshenko %.6e m, relative error %.4f\n", n_len, n_sec,
                n_sec, delta, reference, error);
    EXPECT_LT(delta, reference) << "linear tetrahedra are stiffer than the beam";
    EXPECT_LT(error, previous_error);
    previous_error = error;
  }
  EXPECT_LT(previous_error, 0.15);
}

// ---- bad input --------------------------------------------------------------------------------

TEST(CorotationalTetrahedra, InvertedElementIsInputErrorNamingIt) {
  TetMesh m = block_mesh(1, 1, 1, 0.01, 0.01, 0.01);
  std::swap(m.T(3, 1), m.T(3, 2));
  try {
    const CorotationalTetrahedra ff(m.X, m.T, kMaterial);
    FAIL() << "expected InputError";
  } catch (const InputError& e) {
    EXPECT_EQ(e.where(), "element 3");
    EXPECT_NE(std::string(e.what()).find("element 3"), std::string::npos) << e.what();
  }
  TetMesh flat = block_mesh(1, 1, 1, 0.01, 0.01, 0.01);
  flat.X.row(flat.T(2, 3)) = flat.X.row(flat.T(2, 0));  // a zero-volume element
  EXPECT_THROW(CorotationalTetrahedra(flat.X, flat.T, kMaterial), InputError);
}

TEST(CorotationalTetrahedra, OutOfRangeIndexIsInputError) {
  TetMesh m = block_mesh(1, 1, 1, 0.01, 0.01, 0.01);
  m.T(4, 2) = static_cast<int>(m.X.rows());
  try {
    const CorotationalTetrahedra ff(m.X, m.T, kMaterial);
    FAIL() << "expected InputError";
  } catch (const InputError& e) {
    EXPECT_EQ(e.where(), "element 4");
  }
  m.T(4, 2) = -1;
  EXPECT_THROW(CorotationalTetrahedra(m.X, m.T, kMaterial), InputError);
}

TEST(CorotationalTetrahedra, InvalidMaterialOrPositionsAreInputError) {
  const TetMesh m = block_mesh(1, 1, 1, 0.01, 0.01, 0.01);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  for (const TetrahedronMaterial& bad :
       {TetrahedronMaterial{0.0, 0.3, 1000.0}, TetrahedronMaterial{-1.0, 0.3, 1000.0},
        TetrahedronMaterial{nan, 0.3, 1000.0}, TetrahedronMaterial{1e4, 0.5, 1000.0},
        TetrahedronMaterial{1e4, -1.0, 1000.0}, TetrahedronMaterial{1e4, nan, 1000.0},
        TetrahedronMaterial{1e4, 0.3, 0.0}, TetrahedronMaterial{1e4, 0.3, nan},
        TetrahedronMaterial{std::numeric_limits<double>::infinity(), 0.3, 1000.0}})
    EXPECT_THROW(CorotationalTetrahedra(m.X, m.T, bad), InputError);
  EXPECT_NO_THROW(CorotationalTetrahedra(m.X, m.T, TetrahedronMaterial{1e4, 0.49, 1000.0}));
  Positions X = m.X;
  X(2, 1) = nan;
  EXPECT_THROW(CorotationalTetrahedra(X, m.T, kMaterial), InputError);
}

}  // namespace
}  // namespace isoneedle
