// Corotational CST membrane: polar factor, force = −∂E/∂x, tangent vs finite differences, rigid
// motions (up to π), uniaxial tension of a strip (exact for CST), patch test, lumped mass, bad
// input, no allocation in the hot path.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <numbers>
#include <random>
#include <vector>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/corotational_membrane.hpp"
#include "isoneedle/core/error.hpp"
#include "support/seeded.hpp"

// ---- allocation counter: interposes malloc/calloc/realloc (glibc exports __libc_*), so it sees
// both operator new and Eigen's aligned_malloc. Counts only while g_count_allocations is set.
// Not under AddressSanitizer (scripts/sanitize.sh), which owns malloc itself: there the count
// test is skipped and every other test of this file runs.
#if defined(__SANITIZE_ADDRESS__)
#define ISONEEDLE_COUNT_ALLOCATIONS 0
#else
#define ISONEEDLE_COUNT_ALLOCATIONS 1
#endif
namespace {
std::atomic<bool> g_count_allocations{false};
std::atomic<long> g_allocations{0};
}  // namespace
#if ISONEEDLE_COUNT_ALLOCATIONS
extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* malloc(std::size_t n) {
  if (g_count_allocations.load(std::memory_order_relaxed)) g_allocations.fetch_add(1);
  return __libc_malloc(n);
}
void* calloc(std::size_t n, std::size_t s) {
  if (g_count_allocations.load(std::memory_order_relaxed)) g_allocations.fetch_add(1);
  return __libc_calloc(n, s);
}
void* realloc(void* p, std::size_t n) {
  if (g_count_allocations.load(std::memory_order_relaxed)) g_allocations.fetch_add(1);
  return __libc_realloc(p, n);
}
}
#endif

namespace isoneedle {
namespace {

constexpr double kPi = std::numbers::pi;

MembraneMaterial skin(double nu = 0.3) { return {20e3, nu, 1e-3, 1100.0}; }  // paper: E = 20 kPa, ν = 0.3

ObjectState make_state(const Positions& x) {
  ObjectState s;
  s.positions = x;
  s.velocity = VectorX::Zero(3 * x.rows());
  return s;
}

VectorX force_at(const CorotationalMembrane& m, const Positions& x) {
  VectorX f = VectorX::Zero(3 * x.rows());
  m.add_force(make_state(x), f);
  return f;
}

MatrixX stiffness_at(const CorotationalMembrane& m, const Positions& x, MembraneTangent tangent) {
  CorotationalMembrane copy = m;
  copy.set_tangent(tangent);
  Triplets t;
  copy.add_stiffness(make_state(x), 1.0, t);
  SparseMatrix K(3 * x.rows(), 3 * x.rows());
  K.setFromTriplets(t.begin(), t.end());
  return MatrixX(K);
}

Mat3 random_rotation(std::mt19937& rng, double angle) {
  std::normal_distribution<double> n(0.0, 1.0);
  const Vec3 axis = Vec3(n(rng), n(rng), n(rng)).normalized();
  return Eigen::AngleAxisd(angle, axis).toRotationMatrix();
}

/// x_i = Q X_i + c for every node.
Positions rigid(const Positions& X, const Mat3& Q, const Vec3& c) {
  Positions x = X;
  for (Index i = 0; i < X.rows(); ++i) x.row(i) = (Q * X.row(i).transpose() + c).transpose();
  return x;
}

Positions perturbed(const Positions& X, std::mt19937& rng, double amplitude) {
  std::uniform_real_distribution<double> u(-amplitude, amplitude);
  Positions x = X;
  for (Index i = 0; i < x.rows(); ++i)
    for (int k = 0; k < 3; ++k) x(i, k) += u(rng);
  return x;
}

/// A random well-shaped triangle of size ~1 cm somewhere in 3-D.
Positions random_triangle(std::mt19937& rng) {
  std::uniform_real_distribution<double> u(-0.01, 0.01);
  for (;;) {
    Positions X(3, 3);
    for (int i = 0; i < 3; ++i)
      for (int k = 0; k < 3; ++k) X(i, k) = u(rng);
    const Vec3 e1 = (X.row(1) - X.row(0)).transpose();
    const Vec3 e2 = (X.row(2) - X.row(0)).transpose();
    const double longest = std::max({e1.squaredNorm(), e2.squaredNorm(), (e2 - e1).squaredNorm()});
    if (e1.cross(e2).norm() > 0.3 * longest) return X;
  }
}

Triangles single() {
  Triangles F(1, 3);
  F << 0, 1, 2;
  return F;
}

/// Structured grid of nx × ny cells over [0, Lx] × [0, Ly] (z = 0), each cell split in two
/// triangles along alternating diagonals. Node (i, j) has index j*(nx+1) + i.
void grid(int nx, int ny, double Lx, double Ly, Positions& X, Triangles& F) {
  X.resize((nx + 1) * (ny + 1), 3);
  for (int j = 0; j <= ny; ++j)
    for (int i = 0; i <= nx; ++i) X.row(j * (nx + 1) + i) << Lx * i / nx, Ly * j / ny, 0.0;
  F.resize(2 * nx * ny, 3);
  int f = 0;
  for (int j = 0; j < ny; ++j)
    for (int i = 0; i < nx; ++i) {
      const int a = j * (nx + 1) + i, b = a + 1, c = a + nx + 1, d = c + 1;
      if ((i + j) % 2 == 0) {
        F.row(f++) << a, b, d;
        F.row(f++) << a, d, c;
      } else {
        F.row(f++) << a, b, c;
        F.row(f++) << b, d, c;
      }
    }
}

/// A curved (cylindrical) patch: radius 3 cm, 1 rad of arc, 2 cm long, 4 × 3 cells.
void curved_patch(Positions& X, Triangles& F) {
  grid(4, 3, 1.0, 0.02, X, F);
  for (Index i = 0; i < X.rows(); ++i) {
    const double phi = X(i, 0), y = X(i, 1);
    X.row(i) << 0.03 * std::sin(phi), y, 0.03 * (1.0 - std::cos(phi));
  }
}

double max_abs(const VectorX& v) { return v.cwiseAbs().maxCoeff(); }

/// Central differences of the energy: g_j ≈ (E(x + h e_j) − E(x − h e_j)) / 2h.
VectorX energy_gradient_fd(const CorotationalMembrane& m, const Positions& x, double h) {
  VectorX g(3 * x.rows());
  for (Index j = 0; j < g.size(); ++j) {
    Positions xp = x, xm = x;
    xp(j / 3, j % 3) += h;
    xm(j / 3, j % 3) -= h;
    g[j] = (m.potential_energy(make_state(xp)) - m.potential_energy(make_state(xm))) / (2.0 * h);
  }
  return g;
}

/// Central differences of the force: K_:j ≈ −(f(x + h e_j) − f(x − h e_j)) / 2h.
MatrixX stiffness_fd(const CorotationalMembrane& m, const Positions& x, double h) {
  const Index n = 3 * x.rows();
  MatrixX K(n, n);
  for (Index j = 0; j < n; ++j) {
    Positions xp = x, xm = x;
    xp(j / 3, j % 3) += h;
    xm(j / 3, j % 3) -= h;
    K.col(j) = -(force_at(m, xp) - force_at(m, xm)) / (2.0 * h);
  }
  return K;
}

/// Newton on f_int(x) + f_ext = 0 over the DOFs not in `fixed` (exact tangent). Returns the
/// iteration count; fails the test if the residual does not drop below `tol` (N).
int static_solve(const CorotationalMembrane& m, Positions& x, const VectorX& f_ext, const std::vector<bool>& fixed,
                 double tol) {
  std::vector<Index> free;
  for (Index j = 0; j < static_cast<Index>(fixed.size()); ++j)
    if (!fixed[static_cast<std::size_t>(j)]) free.push_back(j);
  const Index nf = static_cast<Index>(free.size());
  for (int it = 0; it < 30; ++it) {
    const VectorX g = force_at(m, x) + f_ext;
    VectorX gf(nf);
    for (Index a = 0; a < nf; ++a) gf[a] = g[free[a]];
    if (max_abs(gf) <= tol) return it;
    const MatrixX K = stiffness_at(m, x, MembraneTangent::exact);
    MatrixX Kf(nf, nf);
    for (Index a = 0; a < nf; ++a)
      for (Index b = 0; b < nf; ++b) Kf(a, b) = K(free[a], free[b]);
    const VectorX dx = Kf.partialPivLu().solve(gf);  // −K dx = −g
    for (Index a = 0; a < nf; ++a) x(free[a] / 3, free[a] % 3) += dx[a];
  }
  ADD_FAILURE() << "static solve did not converge: residual " << [&] {
    const VectorX g = force_at(m, x) + f_ext;
    double r = 0.0;
    for (Index j : free) r = std::max(r, std::abs(g[j]));
    return r;
  }() << " N, tolerance " << tol << " N";
  return -1;
}

// ---------------------------------------------------------------------------------------------

TEST(MembraneMaterial, ValidatesEveryField) {
  EXPECT_NO_THROW(validate(skin()));
  const double nan = std::nan("");
  const std::vector<MembraneMaterial> bad = {
      {0.0, 0.3, 1e-3, 1e3},  {-1.0, 0.3, 1e-3, 1e3}, {nan, 0.3, 1e-3, 1e3},  {2e4, 0.5, 1e-3, 1e3},
      {2e4, -1.0, 1e-3, 1e3}, {2e4, nan, 1e-3, 1e3},  {2e4, 0.3, 0.0, 1e3},   {2e4, 0.3, -1e-3, 1e3},
      {2e4, 0.3, INFINITY, 1e3}, {2e4, 0.3, 1e-3, 0.0}, {2e4, 0.3, 1e-3, nan}, {INFINITY, 0.3, 1e-3, 1e3}};
  for (const auto& m : bad) EXPECT_THROW(validate(m), InputError);
  try {
    validate({2e4, 0.3, -1e-3, 1e3}, "skin.material");
    FAIL() << "expected InputError";
  } catch (const InputError& e) {
    EXPECT_EQ(e.where(), "skin.material");
    EXPECT_NE(std::string(e.what()).find("thickness"), std::string::npos) << e.what();
  }
  // The constructor validates too.
  Positions X(3, 3);
  X << 0, 0, 0, 1, 0, 0, 0, 1, 0;
  EXPECT_THROW(CorotationalMembrane(X, single(), MembraneMaterial{2e4, 0.6, 1e-3, 1e3}), InputError);
}

TEST(CorotationalMembrane, BadMeshNamesTriangleOrNode) {
  Positions X(4, 3);
  X << 0, 0, 0, 1, 0, 0, 0, 1, 0, 2, 0, 0;
  const auto where_of = [&](const Positions& P, const Triangles& F) -> std::string {
    try {
      CorotationalMembrane m(P, F, skin());
      return "no error";
    } catch (const InputError& e) {
      return e.where() + " | " + e.what();
    }
  };
  Triangles F(3, 3);
  F << 0, 1, 2, 1, 3, 2, 0, 1, 4;  // triangle 2: index 4 out of range
  EXPECT_EQ(where_of(X, F).rfind("triangle 2 |", 0), 0u) << where_of(X, F);
  F.row(2) << 0, -1, 2;  // negative index
  EXPECT_EQ(where_of(X, F).rfind("triangle 2 |", 0), 0u) << where_of(X, F);
  F << 0, 1, 2, 0, 1, 3, 1, 3, 2;  // triangle 1: collinear nodes 0, 1, 3 (zero area)
  EXPECT_EQ(where_of(X, F).rfind("triangle 1 |", 0), 0u) << where_of(X, F);
  EXPECT_NE(where_of(X, F).find("degenerate"), std::string::npos);
  F << 0, 1, 2, 1, 1, 2, 1, 3, 2;  // triangle 1: repeated node
  EXPECT_EQ(where_of(X, F).rfind("triangle 1 |", 0), 0u) << where_of(X, F);
  F << 0, 1, 2, 1, 3, 2, 0, 2, 3;
  EXPECT_EQ(where_of(X, F), "no error");
  Positions Xn = X;
  Xn(3, 1) = std::nan("");
  EXPECT_EQ(where_of(Xn, F).rfind("node 3 |", 0), 0u) << where_of(Xn, F);
}

TEST(CorotationalMembrane, WrongStateIsAContractViolation) {
  Positions X(3, 3);
  X << 0, 0, 0, 1, 0, 0, 0, 1, 0;
  CorotationalMembrane m(X, single(), skin());
  ObjectState s = make_state(X);
  s.orientations.assign(3, Quat::Identity());
  EXPECT_THROW(m.potential_energy(s), ContractViolation);
  ObjectState small = make_state(X.topRows(2));
  VectorX f = VectorX::Zero(6);
  EXPECT_THROW(m.add_force(small, f), ContractViolation);
}

TEST(MembranePolarDecomposition, MatchesSymmetricSquareRoot) {
  SEEDED_RNG(rng);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (int trial = 0; trial < 200; ++trial) {
    Mat32 F;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 2; ++j) F(i, j) = u(rng);
    Mat32 R;
    Eigen::Matrix2d S;
    membrane_polar_decomposition(F, R, S);
    EXPECT_LE((R.transpose() * R - Eigen::Matrix2d::Identity()).norm(), 1e-14);
    EXPECT_LE((R * S - F).norm(), 1e-13 * F.norm());
    EXPECT_EQ(S(0, 1), S(1, 0));
    // Reference: (FᵀF)^{1/2} by a symmetric eigen-decomposition, R = F (FᵀF)^{-1/2}.
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> eig(F.transpose() * F);
    const Eigen::Matrix2d sqrtC = eig.eigenvectors() * eig.eigenvalues().cwiseSqrt().asDiagonal() *
                                  eig.eigenvectors().transpose();
    EXPECT_LE((S - sqrtC).norm(), 1e-12 * S.norm());
    EXPECT_LE((R - F * sqrtC.inverse()).norm(), 1e-9);
  }
  // Rank-deficient F (collapsed triangle): R still orthonormal and finite, R S = F, S ⪰ 0.
  for (const Mat32& F : {Mat32((Mat32() << 1, 2, 0, 0, 0, 0).finished()), Mat32::Zero().eval(),
                         Mat32((Mat32() << 0, 0, 0, 0, 0, 3).finished())}) {
    Mat32 R;
    Eigen::Matrix2d S;
    membrane_polar_decomposition(F, R, S);
    EXPECT_TRUE(R.allFinite());
    EXPECT_LE((R.transpose() * R - Eigen::Matrix2d::Identity()).norm(), 1e-14);
    EXPECT_LE((R * S - F).norm(), 1e-14);
    EXPECT_GE(Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d>(S).eigenvalues().minCoeff(), -1e-14);
  }
}

TEST(CorotationalMembrane, ForceIsMinusEnergyGradient) {
  SEEDED_RNG(rng);
  const double h = 1e-7;  // m, against ~1 cm elements
  // Single triangles under random in-plane + out-of-plane deformation and rotation.
  for (int trial = 0; trial < 10; ++trial) {
    const Positions X = random_triangle(rng);
    CorotationalMembrane m(X, single(), skin(trial % 2 ? 0.3 : 0.0));
    const Positions x = rigid(perturbed(X, rng, 0.002), random_rotation(rng, 3.0), Vec3(0.1, -0.2, 0.05));
    const VectorX f = force_at(m, x);
    const VectorX g = energy_gradient_fd(m, x, h);
    ASSERT_GT(max_abs(f), 1e-6);
    EXPECT_LE(max_abs(f + g), 1e-6 * max_abs(f)) << "trial " << trial;
  }
  // Purely out-of-plane motion of one node of a flat triangle.
  {
    Positions X(3, 3);
    X << 0, 0, 0, 0.01, 0, 0, 0.003, 0.008, 0;
    CorotationalMembrane m(X, single(), skin());
    Positions x = X;
    x(2, 2) = 0.004;
    const VectorX f = force_at(m, x);
    EXPECT_LE(max_abs(f + energy_gradient_fd(m, x, h)), 1e-6 * max_abs(f));
    EXPECT_GT(m.potential_energy(make_state(x)), 0.0);
  }
  // Curved patch (not planar overall).
  Positions X;
  Triangles F;
  curved_patch(X, F);
  CorotationalMembrane m(X, F, skin());
  for (int trial = 0; trial < 3; ++trial) {
    const Positions x = rigid(perturbed(X, rng, 0.0015), random_rotation(rng, 2.0), Vec3::Zero());
    const VectorX f = force_at(m, x);
    EXPECT_LE(max_abs(f + energy_gradient_fd(m, x, h)), 1e-6 * max_abs(f)) << "patch trial " << trial;
    // Internal forces are self-equilibrated: zero resultant and zero moment.
    Vec3 resultant = Vec3::Zero(), moment = Vec3::Zero();
    for (Index i = 0; i < x.rows(); ++i) {
      resultant += f.segment<3>(3 * i);
      moment += x.row(i).transpose().cross(Vec3(f.segment<3>(3 * i)));
    }
    EXPECT_LE(resultant.norm(), 1e-12 * max_abs(f));
    EXPECT_LE(moment.norm(), 1e-12 * max_abs(f) * 0.1);
  }
}

// The one-pass assembly (one polar decomposition per triangle) must be the two calls, bit for bit.
TEST(CorotationalMembrane, ForceAndStiffnessInOnePassEqualTheTwoCallsExactly) {
  SEEDED_RNG(rng);
  Positions X;
  Triangles F;
  curved_patch(X, F);
  for (const auto tangent : {MembraneTangent::corotational, MembraneTangent::exact}) {
    CorotationalMembrane m(X, F, skin(0.3), tangent);
    const ObjectState state = make_state(rigid(perturbed(X, rng, 0.0015), random_rotation(rng, 2.0), Vec3::Zero()));
    VectorX f_both = VectorX::Constant(state.dof_count(), 0.5), f = f_both;
    Triplets K_both, K;
    m.add_force_and_stiffness(state, 2.5, f_both, K_both);
    m.add_force(state, f);
    m.add_stiffness(state, 2.5, K);
    EXPECT_EQ(f_both, f);
    ASSERT_EQ(K_both.size(), K.size());
    for (std::size_t k = 0; k < K.size(); ++k) {
      ASSERT_EQ(K_both[k].row(), K[k].row());
      ASSERT_EQ(K_both[k].col(), K[k].col());
      ASSERT_EQ(K_both[k].value(), K[k].value()) << "triplet " << k;
    }
  }
}

TEST(CorotationalMembrane, ExactTangentMatchesForceDifferences) {
  SEEDED_RNG(rng);
  const double h = 1e-7;
  const auto check = [&](const CorotationalMembrane& m, const Positions& x, const std::string& what) {
    const MatrixX K = stiffness_at(m, x, MembraneTangent::exact);
    const MatrixX Kfd = stiffness_fd(m, x, h);
    EXPECT_LE((K - Kfd).norm(), 1e-6 * K.norm()) << what;
    EXPECT_LE((K - K.transpose()).norm(), 1e-13 * K.norm()) << what;
    const MatrixX Kc = stiffness_at(m, x, MembraneTangent::corotational);
    EXPECT_LE((Kc - Kc.transpose()).norm(), 1e-13 * Kc.norm()) << what;
    EXPECT_GE(Eigen::SelfAdjointEigenSolver<MatrixX>(Kc).eigenvalues().minCoeff(), -1e-12 * Kc.norm()) << what;
    // Deformed: the exact tangent carries the ∂R/∂x terms the corotational one drops.
    EXPECT_GT((K - Kc).norm(), 1e-4 * K.norm()) << what;
  };
  for (int trial = 0; trial < 10; ++trial) {
    const Positions X = random_triangle(rng);
    CorotationalMembrane m(X, single(), skin());
    check(m, rigid(perturbed(X, rng, 0.002), random_rotation(rng, 2.5), Vec3(0.3, 0, 0)),
          "triangle " + std::to_string(trial));
  }
  Positions X;
  Triangles F;
  curved_patch(X, F);
  CorotationalMembrane m(X, F, skin(0.45));
  check(m, perturbed(X, rng, 0.0015), "curved patch");
}

TEST(CorotationalMembrane, TangentsAgreeAtZeroStrainUnderAnyRotation) {
  SEEDED_RNG(rng);
  Positions X;
  Triangles F;
  curved_patch(X, F);
  CorotationalMembrane m(X, F, skin());
  for (double angle : {0.0, 0.7, 2.0, kPi - 1e-9, kPi}) {
    const Positions x = rigid(X, random_rotation(rng, angle), Vec3(0.5, 0.1, -0.2));
    const MatrixX Ke = stiffness_at(m, x, MembraneTangent::exact);
    const MatrixX Kc = stiffness_at(m, x, MembraneTangent::corotational);
    EXPECT_LE((Ke - Kc).norm(), 1e-10 * Kc.norm()) << "angle " << angle;
    EXPECT_GT(Kc.norm(), 1.0);
  }
}

TEST(CorotationalMembrane, RigidMotionsAreForceAndEnergyFree) {
  SEEDED_RNG(rng);
  Positions X;
  Triangles F;
  curved_patch(X, F);
  CorotationalMembrane m(X, F, skin());
  const MembraneMaterial mat = m.material();
  double area = 0.0;
  for (Index f = 0; f < m.element_count(); ++f) area += m.rest_area(f);
  const double energy_scale = mat.young_modulus * mat.thickness * area;  // J at unit strain
  const double force_scale = mat.young_modulus * mat.thickness * 0.03;    // N at unit strain
  std::uniform_real_distribution<double> u(0.0, kPi);
  std::vector<double> angles = {kPi, kPi, kPi / 2, 1e-8};
  for (int i = 0; i < 8; ++i) angles.push_back(u(rng));
  for (double angle : angles) {
    const Positions x = rigid(X, random_rotation(rng, angle), Vec3(u(rng), -u(rng), 0.3));
    EXPECT_LE(m.potential_energy(make_state(x)), 1e-26 * energy_scale) << "angle " << angle;
    EXPECT_LE(max_abs(force_at(m, x)), 1e-12 * force_scale) << "angle " << angle;
  }
  // A π rotation about an axis in the plane of a flat triangle flips it over: still strain-free.
  Positions T(3, 3);
  T << 0, 0, 0, 0.01, 0, 0, 0.002, 0.009, 0;
  CorotationalMembrane tri(T, single(), skin());
  const Positions flipped = rigid(T, Eigen::AngleAxisd(kPi, Vec3::UnitX()).toRotationMatrix(), Vec3::Zero());
  EXPECT_LE(tri.potential_energy(make_state(flipped)), 1e-30);
  EXPECT_LE(max_abs(force_at(tri, flipped)), 1e-14);
}

TEST(CorotationalMembrane, ZeroWorkAlongARotationPath) {
  SEEDED_RNG(rng);
  Positions X;
  Triangles F;
  curved_patch(X, F);
  CorotationalMembrane m(X, F, skin());
  const Positions deformed = perturbed(X, rng, 0.002);
  const double e0 = m.potential_energy(make_state(deformed));
  ASSERT_GT(e0, 0.0);
  std::normal_distribution<double> n(0.0, 1.0);
  const Vec3 axis = Vec3(n(rng), n(rng), n(rng)).normalized();
  const int steps = 64;
  double work = 0.0, magnitude = 0.0;
  const auto at = [&](double theta) { return rigid(deformed, Eigen::AngleAxisd(theta, axis).toRotationMatrix(), Vec3::Zero()); };
  for (int k = 0; k < steps; ++k) {
    const double t0 = kPi * k / steps, t1 = kPi * (k + 1) / steps;
    const Positions x0 = at(t0), x1 = at(t1), xm = at(0.5 * (t0 + t1));
    const VectorX f = force_at(m, xm);
    const Positions dx = x1 - x0;
    VectorX dflat(3 * dx.rows());  // DOF order 3i + k
    for (Index i = 0; i < dx.rows(); ++i) dflat.segment<3>(3 * i) = dx.row(i).transpose();
    work += f.dot(dflat);
    magnitude += f.norm() * dflat.norm();
    EXPECT_NEAR(m.potential_energy(make_state(x1)), e0, 1e-12 * e0);
  }
  ASSERT_GT(magnitude, 0.0);
  EXPECT_LE(std::abs(work), 1e-12 * magnitude);
}

/// Strip L × W in the xy plane: nodes at x = 0 held in x, node 0 held in y, all z held; the x = L
/// edge carries a total force P (consistent nodal loads of a uniform traction).
struct StripResult {
  Positions x;
  Positions X;
  double strain_x;  // expected P / (E t W)
};

StripResult pull_strip(double nu, bool linear) {
  const int nx = 10, ny = 4;
  const double L = 0.1, W = 0.02;
  StripResult r;
  Triangles F;
  grid(nx, ny, L, W, r.X, F);
  const MembraneMaterial mat = skin(nu);
  CorotationalMembrane m(r.X, F, mat);
  const double P = 4e-4;  // N: axial strain 1e-3
  r.strain_x = P / (mat.young_modulus * mat.thickness * W);
  const Index n = r.X.rows();
  VectorX f_ext = VectorX::Zero(3 * n);
  std::vector<bool> fixed(static_cast<std::size_t>(3 * n), false);
  for (int j = 0; j <= ny; ++j) {
    const int left = j * (nx + 1), right = left + nx;
    fixed[static_cast<std::size_t>(3 * left)] = true;
    const double share = (j == 0 || j == ny) ? 0.5 : 1.0;
    f_ext[3 * right] = P * share / ny;
  }
  fixed[1] = true;
  for (Index i = 0; i < n; ++i) fixed[static_cast<std::size_t>(3 * i + 2)] = true;
  r.x = r.X;
  if (linear) {
    // Linear static solve K₀ u = f_ext with the rest tangent (Eigen dense LDLᵀ on free DOFs).
    const MatrixX K = stiffness_at(m, r.X, MembraneTangent::corotational);
    std::vector<Index> fr;
    for (Index j = 0; j < 3 * n; ++j)
      if (!fixed[static_cast<std::size_t>(j)]) fr.push_back(j);
    const Index nf = static_cast<Index>(fr.size());
    MatrixX Kf(nf, nf);
    VectorX bf(nf);
    for (Index a = 0; a < nf; ++a) {
      bf[a] = f_ext[fr[a]];
      for (Index b = 0; b < nf; ++b) Kf(a, b) = K(fr[a], fr[b]);
    }
    const Eigen::LDLT<MatrixX> ldlt(Kf);
    EXPECT_EQ(ldlt.info(), Eigen::Success);
    const VectorX u = ldlt.solve(bf);
    for (Index a = 0; a < nf; ++a) r.x(fr[a] / 3, fr[a] % 3) += u[a];
  } else {
    EXPECT_GE(static_solve(m, r.x, f_ext, fixed, 1e-11 * P), 1);
  }
  return r;
}

TEST(CorotationalMembrane, UniaxialTensionOfAStrip) {
  for (double nu : {0.0, 0.3}) {
    for (bool linear : {true, false}) {
      SCOPED_TRACE("nu " + std::to_string(nu) + (linear ? " linear solve" : " Newton"));
      const StripResult r = pull_strip(nu, linear);
      const double eps = r.strain_x;
      const double L = 0.1;
      // Elongation of the loaded edge: δ = P L / (E t W).
      double elongation = 0.0;
      int count = 0;
      for (Index i = 0; i < r.X.rows(); ++i)
        if (r.X(i, 0) == L) {
          elongation += r.x(i, 0) - r.X(i, 0);
          ++count;
        }
      elongation /= count;
      EXPECT_NEAR(elongation, eps * L, 1e-8 * eps * L);
      // Every node: u_x = ε X, u_y = −ν ε Y (free lateral contraction), u_z = 0.
      for (Index i = 0; i < r.X.rows(); ++i) {
        EXPECT_NEAR(r.x(i, 0) - r.X(i, 0), eps * r.X(i, 0), 1e-8 * eps * L) << "node " << i;
        EXPECT_NEAR(r.x(i, 1) - r.X(i, 1), -nu * eps * r.X(i, 1), 1e-8 * eps * L) << "node " << i;
        EXPECT_EQ(r.x(i, 2), 0.0);
      }
    }
  }
}

TEST(CorotationalMembrane, PatchTestReproducesAffineMotion) {
  SEEDED_RNG(rng);
  Positions X;
  Triangles F;
  const int n = 4;
  grid(n, n, 0.04, 0.04, X, F);
  std::uniform_real_distribution<double> jitter(-0.002, 0.002);
  std::vector<bool> boundary(static_cast<std::size_t>(X.rows()));
  for (int j = 0; j <= n; ++j)
    for (int i = 0; i <= n; ++i) {
      const int v = j * (n + 1) + i;
      boundary[static_cast<std::size_t>(v)] = (i == 0 || j == 0 || i == n || j == n);
      if (!boundary[static_cast<std::size_t>(v)]) X.row(v) += Eigen::RowVector3d(jitter(rng), jitter(rng), 0.0);
    }
  CorotationalMembrane m(X, F, skin(0.3));
  // Affine in-plane map: an in-plane rotation of 0.4 rad times a stretch with shear.
  std::uniform_real_distribution<double> u(-0.05, 0.05);
  Eigen::Matrix2d A = Eigen::Rotation2Dd(0.4).toRotationMatrix() *
                      (Eigen::Matrix2d() << 1.0 + u(rng), u(rng), u(rng), 1.0 + u(rng)).finished();
  const Eigen::Vector2d c(0.01, -0.003);
  Positions affine = X;
  for (Index i = 0; i < X.rows(); ++i) affine.block<1, 2>(i, 0) = (A * X.block<1, 2>(i, 0).transpose() + c).transpose();
  // (1) Static solve: boundary prescribed, interior starts from the rigid part of the map only
  // (the solve must find the stretch and shear), z held (a flat membrane has no out-of-plane
  // stiffness).
  Positions x = X;
  const Eigen::Matrix2d rotation_only = Eigen::Rotation2Dd(0.4).toRotationMatrix();
  for (Index i = 0; i < X.rows(); ++i) x.block<1, 2>(i, 0) = (rotation_only * X.block<1, 2>(i, 0).transpose() + c).transpose();
  std::vector<bool> fixed(static_cast<std::size_t>(3 * X.rows()), false);
  for (Index i = 0; i < X.rows(); ++i) {
    fixed[static_cast<std::size_t>(3 * i + 2)] = true;
    if (boundary[static_cast<std::size_t>(i)]) {
      x.row(i) = affine.row(i);
      fixed[static_cast<std::size_t>(3 * i)] = fixed[static_cast<std::size_t>(3 * i + 1)] = true;
    }
  }
  const VectorX f_boundary = force_at(m, affine);
  EXPECT_GE(static_solve(m, x, VectorX::Zero(3 * X.rows()), fixed, 1e-12 * max_abs(f_boundary)), 1);
  EXPECT_LE((x - affine).cwiseAbs().maxCoeff(), 1e-10 * 0.04);
  // (2) The affine state, lifted into 3-D by a rigid motion, has zero interior force and the same
  // stress in every triangle.
  const Positions lifted = rigid(affine, random_rotation(rng, 2.0), Vec3(0.1, 0.2, 0.3));
  const VectorX f = force_at(m, lifted);
  ASSERT_GT(max_abs(f), 1e-6);
  for (Index i = 0; i < X.rows(); ++i)
    if (!boundary[static_cast<std::size_t>(i)]) {
      EXPECT_LE(f.segment<3>(3 * i).norm(), 1e-11 * max_abs(f)) << "node " << i;
    }
  const ObjectState s = make_state(lifted);
  // Same stress tensor in world-aligned rest coordinates for every triangle (rest frames differ).
  const auto world_stress = [&](Index f) {
    const Mat32& P = m.rest_frame(f);
    return Eigen::Matrix3d(P * m.element_stress(s, f) * P.transpose());
  };
  for (Index t = 1; t < m.element_count(); ++t)
    EXPECT_LE((world_stress(t) - world_stress(0)).norm(), 1e-9 * world_stress(0).norm()) << "triangle " << t;
  EXPECT_GT(m.element_von_mises(s).minCoeff(), 0.0);
}

TEST(CorotationalMembrane, FlatMembraneHasNoOutOfPlaneStiffnessUnlessTensioned) {
  Positions X;
  Triangles F;
  grid(3, 3, 0.03, 0.03, X, F);
  CorotationalMembrane m(X, F, skin());
  const Index node = 5;  // interior
  VectorX w = VectorX::Zero(3 * X.rows());
  w[3 * node + 2] = 1.0;
  const MatrixX Kc = stiffness_at(m, X, MembraneTangent::corotational);
  EXPECT_LE((Kc * w).norm(), 1e-12 * Kc.norm());
  // Pre-stretched by 1 % in both directions: the exact tangent carries the tension stiffness.
  const Positions stretched = X * 1.01;
  const MatrixX Ke = stiffness_at(m, stretched, MembraneTangent::exact);
  EXPECT_GT(w.dot(Ke * w), 1e-3 * Ke.norm() * 0.01);
  EXPECT_LE((stiffness_at(m, stretched, MembraneTangent::corotational) * w).norm(), 1e-12 * Kc.norm());
}

TEST(CorotationalMembrane, LumpedMassIsOneThirdPerNode) {
  Positions X(4, 3);
  X << 0, 0, 0, 0.02, 0, 0, 0, 0.01, 0, 0.02, 0.01, 0.005;
  Triangles F(2, 3);
  F << 0, 1, 2, 1, 3, 2;
  const MembraneMaterial mat = skin();
  CorotationalMembrane m(X, F, mat);
  EXPECT_NEAR(m.rest_area(0), 0.5 * 0.02 * 0.01, 1e-18);
  VectorX mass = VectorX::Constant(12, 1.0);
  m.add_lumped_mass(mass);
  const double rt = mat.density * mat.thickness;
  const double m0 = rt * m.rest_area(0) / 3.0, m1 = rt * m.rest_area(1) / 3.0;
  for (int k = 0; k < 3; ++k) {
    EXPECT_DOUBLE_EQ(mass[0 + k], 1.0 + m0);
    EXPECT_DOUBLE_EQ(mass[3 + k], 1.0 + m0 + m1);
    EXPECT_DOUBLE_EQ(mass[6 + k], 1.0 + m0 + m1);
    EXPECT_DOUBLE_EQ(mass[9 + k], 1.0 + m1);
  }
  VectorX fresh = VectorX::Zero(12);
  m.add_lumped_mass(fresh);
  EXPECT_NEAR(fresh.sum(), 3.0 * rt * (m.rest_area(0) + m.rest_area(1)), 1e-14 * fresh.sum());
}

TEST(CorotationalMembrane, HotPathAllocatesNothingAndPatternIsFixed) {
  if (!ISONEEDLE_COUNT_ALLOCATIONS) GTEST_SKIP() << "allocations are not counted under AddressSanitizer";
  SEEDED_RNG(rng);
  Positions X;
  Triangles F;
  curved_patch(X, F);
  CorotationalMembrane m(X, F, skin());
  const ObjectState s0 = make_state(X);
  const ObjectState s1 = make_state(perturbed(X, rng, 0.002));
  VectorX f = VectorX::Zero(3 * X.rows());
  Triplets K0, K1;
  K0.reserve(static_cast<std::size_t>(81 * F.rows()));
  K1.reserve(static_cast<std::size_t>(3 * 81 * F.rows()));
  m.add_stiffness(s0, 1.0, K0);
  g_allocations = 0;
  g_count_allocations = true;
  m.add_force(s1, f);
  m.add_stiffness(s1, 2.0, K1);
  m.set_tangent(MembraneTangent::exact);
  m.add_stiffness(s1, 1.0, K1);
  const double e = m.potential_energy(s1);
  g_count_allocations = false;
  EXPECT_EQ(g_allocations.load(), 0);
  EXPECT_GT(e, 0.0);
  ASSERT_EQ(K1.size(), 2 * K0.size());
  for (std::size_t i = 0; i < K0.size(); ++i) {
    EXPECT_EQ(K0[i].row(), K1[i].row());
    EXPECT_EQ(K0[i].col(), K1[i].col());
    EXPECT_EQ(K0[i].row(), K1[i + K0.size()].row());
    EXPECT_EQ(K0[i].col(), K1[i + K0.size()].col());
  }
  // The counter itself works (so the zero above is meaningful).
  g_allocations = 0;
  g_count_allocations = true;
  std::vector<double>* probe = new std::vector<double>(100);
  g_count_allocations = false;
  delete probe;
  EXPECT_GE(g_allocations.load(), 1);
}

}  // namespace
}  // namespace isoneedle
