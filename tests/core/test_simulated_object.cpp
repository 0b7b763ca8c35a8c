// SimulatedObject on the core reference solver (SimplicialSystemSolver), without CHOLMOD: the free
// motion solves A dx = b, the factor view is a valid A = Pᵀ L D Lᵀ P with its elimination tree, and
// the CPU compliance backend on it gives H A⁻¹ Hᵀ and H_O A⁻¹ Hᵀ.
#include <gtest/gtest.h>

#include <Eigen/Dense>

#include "isoneedle/core/box_mesh.hpp"
#include "isoneedle/core/corotational_tetrahedra.hpp"
#include "isoneedle/core/cpu_compliance_backend.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/core/simulated_object.hpp"

namespace isoneedle {
namespace {

std::unique_ptr<SimulatedObject> gel_column(double young = 5e3) {
  const Mesh m = box_tetrahedra(Vec3(0, 0, 0), Vec3(0.02, 0.02, 0.04), 2, 2, 4);
  ObjectState state;
  state.positions = m.vertices;
  std::vector<std::unique_ptr<ForceField>> fields;
  fields.push_back(std::make_unique<CorotationalTetrahedra>(m.vertices, m.tetrahedra, TetrahedronMaterial{young, 0.4, 1000.0}));
  ImplicitEulerParameters p;
  p.gravity = Vec3(0, 0, -9.81);
  auto object = std::make_unique<SimulatedObject>("column", state, std::move(fields), p);
  for (Index v = 0; v < m.vertices.rows(); ++v)
    if (m.vertices(v, 2) == 0.0) object->system().fix_node(v);
  return object;
}

TEST(SimplicialSystemSolver, FreeMotionSolvesTheSystemAndTheViewIsItsFactor) {
  auto object = gel_column();
  object->compute_free_motion();
  const MatrixX A = MatrixX(object->system_matrix());
  const Index n = A.rows();
  // dx_free solves A dx = b: compare with a dense solve of the same A, b recovered as A dx.
  const VectorX& dx = object->free_motion();
  ASSERT_EQ(dx.size(), n);
  EXPECT_GT(dx.norm(), 0.0);  // gravity moves the free nodes
  VectorX x(n);
  object->solver().solve(A * dx, x);
  EXPECT_LT((x - dx).norm(), 1e-9 * dx.norm());

  // The view: A = Pᵀ L D Lᵀ P with (P v)_k = v[perm[k]], unit diagonal first in each column.
  const SparseFactor& f = object->factor_view();
  ASSERT_EQ(f.n, n);
  ASSERT_TRUE(f.is_ldlt());
  MatrixX L = MatrixX::Zero(n, n);
  for (int j = 0; j < f.n; ++j) {
    EXPECT_EQ(f.row_index[static_cast<std::size_t>(f.col_ptr[static_cast<std::size_t>(j)])], j);
    for (int p = f.col_ptr[static_cast<std::size_t>(j)]; p < f.col_ptr[static_cast<std::size_t>(j) + 1]; ++p)
      L(f.row_index[static_cast<std::size_t>(p)], j) = f.values[static_cast<std::size_t>(p)];
    if (f.parent[static_cast<std::size_t>(j)] >= 0) {
      EXPECT_GT(f.parent[static_cast<std::size_t>(j)], j);
    }
  }
  MatrixX PAPt(n, n);
  for (Index r = 0; r < n; ++r)
    for (Index c = 0; c < n; ++c) PAPt(r, c) = A(f.perm[static_cast<std::size_t>(r)], f.perm[static_cast<std::size_t>(c)]);
  const VectorX D = Eigen::Map<const VectorX>(f.diagonal.data(), n);
  EXPECT_LT((L * D.asDiagonal() * L.transpose() - PAPt).norm(), 1e-9 * PAPt.norm());
}

TEST(SimplicialSystemSolver, ComplianceOnItsFactorIsHAInverseHt) {
  auto object = gel_column();
  object->compute_free_motion();
  const Index n = object->state().dof_count();
  // Three point rows on free DOFs of the top and an objective selector of two DOFs.
  SparseMatrix H(3, n), H_O(2, n);
  H.insert(0, n - 1) = 1.0;
  H.insert(1, n - 5) = 0.5;
  H.insert(1, n - 8) = 0.5;
  H.insert(2, n - 12) = 1.0;
  H_O.insert(0, n - 2) = 1.0;
  H_O.insert(1, n - 1) = 1.0;
  CpuComplianceBackend backend(object->factor_view());
  MatrixX W, W_O;
  backend.compute(H, H_O, W, W_O);
  const MatrixX A_inv = MatrixX(object->system_matrix()).inverse();
  const MatrixX W_ref = MatrixX(H) * A_inv * MatrixX(H).transpose();
  const MatrixX W_O_ref = MatrixX(H_O) * A_inv * MatrixX(H).transpose();
  EXPECT_LT((W - W_ref).norm(), 1e-9 * W_ref.norm());
  EXPECT_LT((W_O - W_O_ref).norm(), 1e-9 * W_O_ref.norm());
}

TEST(SimplicialSystemSolver, AnIndefiniteSystemIsANumericalErrorNamingTheObject) {
  // −10¹² N/m on the diagonal of one free DOF: A = M + h·c·D + h²K is indefinite.
  class Indefinite final : public ForceField {
  public:
    explicit Indefinite(Index dof) : m_dof(dof) {}
    double potential_energy(const ObjectState&) const override { return 0; }
    void add_force(const ObjectState&, Eigen::Ref<VectorX>) const override {}
    void add_stiffness(const ObjectState&, double scale, Triplets& K) const override {
      K.emplace_back(static_cast<int>(m_dof), static_cast<int>(m_dof), -1e12 * scale);
    }
    void add_lumped_mass(Eigen::Ref<VectorX>) const override {}

  private:
    Index m_dof;
  };
  const Mesh m = box_tetrahedra(Vec3(0, 0, 0), Vec3(0.02, 0.02, 0.04), 1, 1, 2);
  ObjectState state;
  state.positions = m.vertices;
  std::vector<std::unique_ptr<ForceField>> fields;
  fields.push_back(std::make_unique<CorotationalTetrahedra>(m.vertices, m.tetrahedra, TetrahedronMaterial{5e3, 0.4, 1000.0}));
  fields.push_back(std::make_unique<Indefinite>(state.positions.size() - 1));
  SimulatedObject object("column", state, std::move(fields), ImplicitEulerParameters{});
  try {
    object.compute_free_motion();
    FAIL() << "expected NumericalError";
  } catch (const NumericalError& e) {
    EXPECT_NE(std::string(e.what()).find("object 'column'"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("not positive definite"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace isoneedle
