// The predictors of the four control methods (core/predictor.hpp) on a tiny scene built in code:
// the paper's needle over a small tissue block carrying the tumour, two constraint rows, a given
// λ and free motions. Each predictor's E at ΔX = 0 is checked against its formula computed here
// with dense solves (the compliance W_O and W_E as the compliance phase would compute them); the
// factory gives one predictor per method; [15]'s subset of T by the tip's location.
#include <gtest/gtest.h>

#include <memory>
#include <optional>
#include <vector>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/box_mesh.hpp"
#include "isoneedle/core/corotational_tetrahedra.hpp"
#include "isoneedle/core/inverse_controller.hpp"
#include "isoneedle/core/needle.hpp"
#include "isoneedle/core/predictor.hpp"
#include "isoneedle/core/timoshenko_beam.hpp"

namespace isoneedle {
namespace {

/// rows · A⁻¹ · Hᵀ with A the object's step matrix, dense.
MatrixX through_inverse(const SparseMatrix& rows, const SimulatedObject& object, const SparseMatrix& H) {
  const MatrixX A = MatrixX(object.system_matrix());
  return MatrixX(rows) * A.ldlt().solve(MatrixX(H).transpose());
}

/// The needle (base fixed, pointing down, tip at z = 5 mm) over a 20 mm tissue block whose
/// tetrahedron 0 carries the tumour; both after their free motion (gravity), m = 2 rows: the tip's
/// x against a top node of the block, and a shaft node's y.
struct TinyScene {
  std::unique_ptr<SimulatedObject> needle, tissue;
  std::vector<SimulatedObject*> objects;
  std::optional<TumourPoint> tumour;
  std::vector<SparseMatrix> H, H_O;
  std::vector<MatrixX> W_O;
  MovingPath path{{Vec3(0.002, 0, 0), Vec3(0.006, 0.001, -0.02)}, "tiny path"};
  StepTarget target;
  ConstraintResponse response;
  PredictorSpec spec;
  int needle_dofs = 0, tissue_dofs = 0;

  TinyScene() {
    ImplicitEulerParameters integration;
    integration.time_step = 0.02;
    const NeedleParameters np;
    const ObjectState needle_rest = straight_needle_state(Vec3(0, 0, 0.155), Vec3(0, 0, -1), np);
    std::vector<std::unique_ptr<ForceField>> needle_fields;
    needle_fields.push_back(std::make_unique<CorotationalBeams>(needle_beams(needle_rest, np)));
    needle = std::make_unique<SimulatedObject>("needle", needle_rest, std::move(needle_fields), integration);
    needle->system().fix_node(0);
    const Mesh block = box_tetrahedra(Vec3(-0.01, -0.01, -0.02), Vec3(0.01, 0.01, 0.0), 1, 1, 1);
    ObjectState tissue_rest;
    tissue_rest.positions = block.vertices;
    std::vector<std::unique_ptr<ForceField>> fields;
    fields.push_back(std::make_unique<CorotationalTetrahedra>(block.vertices, block.tetrahedra, TetrahedronMaterial{15e3, 0.45, 1030}));
    tissue = std::make_unique<SimulatedObject>("tissue", tissue_rest, std::move(fields), integration);
    int top = -1;
    for (Index v = 0; v < block.vertices.rows(); ++v) {
      if (block.vertices(v, 2) < -0.02 + 1e-9) tissue->system().fix_node(v);
      else top = static_cast<int>(v);
    }
    needle->compute_free_motion();
    tissue->compute_free_motion();
    objects = {needle.get(), tissue.get()};
    needle_dofs = static_cast<int>(needle->state().dof_count());
    tissue_dofs = static_cast<int>(tissue->state().dof_count());

    PointInTetrahedron p;
    for (int c = 0; c < 4; ++c) p.nodes[static_cast<std::size_t>(c)] = block.tetrahedra(0, c);
    p.barycentric = Eigen::Vector4d(0.1, 0.2, 0.3, 0.4);
    tumour = TumourPoint{1, 0, p, Vec3(0.001, 0, 0)};

    const int tip = static_cast<int>(needle->state().node_count()) - 1;
    Triplets tn{{0, 6 * tip, 1.0}, {1, 6 * 7 + 1, 1.0}}, tt{{0, 3 * top, -1.0}};
    H = {SparseMatrix(2, needle_dofs), SparseMatrix(2, tissue_dofs)};
    H[0].setFromTriplets(tn.begin(), tn.end());
    H[1].setFromTriplets(tt.begin(), tt.end());
    H_O = InverseController::objective_selectors(objects, tumour);
    W_O = {through_inverse(H_O[0], *needle, H[0]), through_inverse(H_O[1], *tissue, H[1])};
    // λ that moves the tip by about 1 mm: a correction of first order, large enough that the
    // angles' linearization shows.
    const double scale = 1e-3 / std::abs((W_O[0] * Eigen::Vector2d(1, 1))[3 * tip]);
    response.lambda = scale * Eigen::Vector2d(1.0, -0.7);
    response.dx = needle->free_motion();

    const Vec3 tumour_now = tumour_position();
    target = StepTarget{&path, path.planned().front(), tumour_now + tumour->offset, tumour_now,
                        path.planned_at(0.6 * path.length(), 0.15 / np.edges)};
    spec.objectives = ObjectiveSet{};  // e_p, θ₁, θ₂, e_rcm
    spec.parameters.objective_weights = default_objective_weights(spec.objectives);
    spec.tumour = tumour;
    spec.tumour_selector = H_O[1];
    spec.object_count = objects.size();
  }

  Vec3 tumour_position() const { return tetrahedron_point_position(tissue->state().positions, tumour->point); }
  PredictionStep step(int tip_location = 2) const { return {&objects, &H, &W_O, 2, target, tip_location}; }

  /// Positions x + dx (translations, `#N by 3`) of an object of `d` DOFs per node.
  static Positions moved(const Positions& x, const VectorX& dx, int d) {
    Positions out = x;
    for (Index i = 0; i < x.rows(); ++i) out.row(i) += dx.segment<3>(d * i).transpose();
    return out;
  }
  /// E non-linear on a needle configuration and a tumour point.
  VectorX objectives_at(const Positions& needle_nodes, const Vec3& tumour_point) const {
    ObjectiveInputs in;
    target.objective_inputs(needle_nodes, tumour_point, in);
    return evaluate_objectives(in, spec.objectives);
  }
};

void expect_near(const VectorX& actual, const VectorX& expected, double tolerance) {
  ASSERT_EQ(actual.size(), expected.size());
  for (Index i = 0; i < actual.size(); ++i) EXPECT_NEAR(actual[i], expected[i], tolerance) << "entry " << i;
}

TEST(Predictor, TheFactoryGivesOnePredictorPerMethod) {
  const TinyScene s;
  EXPECT_EQ(make_predictor(ControlMethod::none, s.spec), nullptr);
  const auto iso = make_predictor(ControlMethod::iso, s.spec);
  const auto linearized = make_predictor(ControlMethod::linearized, s.spec);
  const auto reprojection = make_predictor(ControlMethod::reprojection, s.spec);
  const auto virtual_rows = make_predictor(ControlMethod::virtual_rows, s.spec);
  ASSERT_TRUE(iso && linearized && reprojection && virtual_rows);
  EXPECT_NE(dynamic_cast<const IsoPredictor*>(iso.get()), nullptr);
  EXPECT_EQ(dynamic_cast<const LinearizedPredictor*>(iso.get()), nullptr);
  EXPECT_NE(dynamic_cast<const LinearizedPredictor*>(linearized.get()), nullptr);
  EXPECT_NE(dynamic_cast<const ReprojectionPredictor*>(reprojection.get()), nullptr);
  EXPECT_NE(dynamic_cast<const VirtualPredictor*>(virtual_rows.get()), nullptr);
  EXPECT_EQ(iso->method(), ControlMethod::iso);
  EXPECT_EQ(linearized->method(), ControlMethod::linearized);
  EXPECT_EQ(reprojection->method(), ControlMethod::reprojection);
  EXPECT_EQ(virtual_rows->method(), ControlMethod::virtual_rows);
  // W_O for the isolated positions (iso, linearized); rows of its own for [15] only.
  EXPECT_TRUE(iso->needs_isolated_compliance() && linearized->needs_isolated_compliance());
  EXPECT_FALSE(reprojection->needs_isolated_compliance() || virtual_rows->needs_isolated_compliance());
  EXPECT_TRUE(virtual_rows->has_objective_rows());
  for (const Predictor* p : {iso.get(), linearized.get(), reprojection.get()}) {
    EXPECT_FALSE(p->has_objective_rows());
    EXPECT_EQ(p->objective_rows(0).rows(), 0);
    EXPECT_EQ(p->objective_rows(1).rows(), 0);
    EXPECT_THROW((void)p->objective_compliance(0), ContractViolation);
  }
}

TEST(Predictor, IsoIsTheObjectivesOnTheIsolatedPositions) {
  TinyScene s;
  IsoPredictor iso(s.spec);
  iso.prepare(s.step());
  VectorX e;
  iso.predict(s.step(), s.response, e);
  // x_iso = x + dx_free + W_O λ on the needle's nodes and the tumour's point (eq. (8)).
  const VectorX needle_iso = s.W_O[0] * s.response.lambda;
  Positions x_iso = TinyScene::moved(s.needle->state().positions, s.response.dx, 6);
  for (Index i = 0; i < x_iso.rows(); ++i) x_iso.row(i) += needle_iso.segment<3>(3 * i).transpose();
  const Positions tissue_free = TinyScene::moved(s.tissue->state().positions, s.tissue->free_motion(), 3);
  const Vec3 tumour_iso = tetrahedron_point_position(tissue_free, s.tumour->point) + s.W_O[1] * s.response.lambda;
  expect_near(e, s.objectives_at(x_iso, tumour_iso), 1e-14);
  // e_p = q_target − q_tip, with the target carried by the tumour's predicted motion.
  const Vec3 target = s.target.following(tumour_iso).point;
  const Vec3 tip = x_iso.row(x_iso.rows() - 1).transpose();
  expect_near(e.head<3>(), target - tip, 1e-15);
  EXPECT_GT((tumour_iso - s.target.tumour).norm(), 1e-6);  // the tumour's motion is in it
}

TEST(Predictor, ReprojectionIsTheObjectivesAfterTheFullCorrectionAndMatchesIso) {
  TinyScene s;
  ReprojectionPredictor reprojection(s.spec);
  reprojection.prepare(s.step());
  VectorX e;
  reprojection.predict(s.step(), s.response, e);
  // [16]: dx = dx_free + A⁻¹ Hᵀ λ over every DOF of the needle and the tumour's tissue.
  auto corrected = [&](const SimulatedObject& o, const SparseMatrix& H, const VectorX& dx_free) {
    const MatrixX A = MatrixX(o.system_matrix());
    return VectorX(dx_free + A.ldlt().solve(MatrixX(H).transpose() * s.response.lambda));
  };
  const Positions needle_after =
      TinyScene::moved(s.needle->state().positions, corrected(*s.needle, s.H[0], s.response.dx), 6);
  const Positions tissue_after =
      TinyScene::moved(s.tissue->state().positions, corrected(*s.tissue, s.H[1], s.tissue->free_motion()), 3);
  const VectorX expected = s.objectives_at(needle_after, tetrahedron_point_position(tissue_after, s.tumour->point));
  expect_near(e, expected, 1e-12);
  // The same numbers as iso: W_O is the isolated part of the same correction.
  IsoPredictor iso(s.spec);
  VectorX e_iso;
  iso.predict(s.step(), s.response, e_iso);
  expect_near(e, e_iso, 1e-10);
}

TEST(Predictor, LinearizedIsTheFirstOrderObjectivesOnTheIsolatedPositions) {
  TinyScene s;
  LinearizedPredictor linearized(s.spec);
  linearized.prepare(s.step());
  VectorX e;
  linearized.predict(s.step(), s.response, e);
  IsoPredictor iso(s.spec);
  VectorX e_iso;
  iso.predict(s.step(), s.response, e_iso);
  // Expanded at the start of the step: the needle and the tumour where they are.
  ObjectiveInputs at, moved;
  s.target.objective_inputs(s.needle->state().positions, s.target.tumour, at);
  const VectorX needle_iso = s.W_O[0] * s.response.lambda;
  Positions x_iso = TinyScene::moved(s.needle->state().positions, s.response.dx, 6);
  for (Index i = 0; i < x_iso.rows(); ++i) x_iso.row(i) += needle_iso.segment<3>(3 * i).transpose();
  const Positions tissue_free = TinyScene::moved(s.tissue->state().positions, s.tissue->free_motion(), 3);
  s.target.objective_inputs(x_iso, tetrahedron_point_position(tissue_free, s.tumour->point) + s.W_O[1] * s.response.lambda, moved);
  expect_near(e, evaluate_linearized(at, moved, s.spec.objectives), 1e-14);
  // e_p is linear: the same as iso; θ₁ differs by the linearization error (second order).
  expect_near(e.head<3>(), e_iso.head<3>(), 1e-15);
  EXPECT_GT(std::abs(e[3] - e_iso[3]), 1e-9);
}

TEST(Predictor, VirtualIsReadFromTheExtendedConstraintSpace) {
  TinyScene s;
  // The target at the path's end: it follows the tumour by a translation, so [15]'s rows are
  // exact for e_p.
  s.target.planned = s.path.planned_at(s.path.length(), 0.15 / 13);
  VirtualPredictor v(s.spec);
  v.build_rows(s.objects, s.target);
  const SparseMatrix H_E0 = v.objective_rows(0), H_E1 = v.objective_rows(1);
  // The needle's rows: the objectives linearized at the start of the step, over its DOFs.
  ObjectiveInputs at;
  s.target.objective_inputs(s.needle->state().positions, s.target.tumour, at);
  const VirtualObjectiveRows rows = virtual_objective_rows(at, s.spec.objectives, 6);
  ASSERT_EQ(H_E0.rows(), rows.needle.rows());
  EXPECT_EQ((MatrixX(H_E0) - MatrixX(rows.needle)).norm(), 0.0);
  // The tumour's rows: ∂E/∂q_target through the tumour's material point (4 nodes × 3).
  ASSERT_EQ(H_E1.rows(), rows.target.rows());
  EXPECT_NEAR((MatrixX(H_E1) - rows.target * MatrixX(s.H_O[1])).norm(), 0.0, 1e-8);
  // The compliance phase's W_E = H_E A⁻¹ Hᵀ per object; E = E(at) + Σ_o H_E,o dx_o + Σ_o W_E,o λ.
  v.objective_compliance(0) = through_inverse(H_E0, *s.needle, s.H[0]);
  v.objective_compliance(1) = through_inverse(H_E1, *s.tissue, s.H[1]);
  v.prepare(s.step());
  VectorX e;
  v.predict(s.step(), s.response, e);
  const VectorX expected = rows.value + H_E0 * s.response.dx + H_E1 * s.tissue->free_motion() +
                           (v.objective_compliance(0) + v.objective_compliance(1)) * s.response.lambda;
  expect_near(e, expected, 1e-14);
  // e_p is linear in the positions: the same as iso's.
  IsoPredictor iso(s.spec);
  VectorX e_iso;
  iso.predict(s.step(), s.response, e_iso);
  expect_near(e.head<3>(), e_iso.head<3>(), 1e-12);
  // Without λ and the needle's free motion: E(at) and the tumour's free motion through its rows.
  const ConstraintResponse still{VectorX::Zero(2), VectorX::Zero(s.needle_dofs)};
  v.predict(s.step(), still, e);
  expect_near(e, evaluate_objectives(at, s.spec.objectives) + H_E1 * s.tissue->free_motion(), 1e-14);
}

TEST(Predictor, VirtualWeighsTheSubsetOfTByTheTipsLocation) {
  TinyScene s;
  VirtualPredictor v(s.spec);
  v.build_rows(s.objects, s.target);
  for (int o = 0; o < 2; ++o) v.objective_compliance(o).setZero(v.objective_rows(o).rows(), 2);
  const VectorX& all = s.spec.parameters.objective_weights;  // e_p (3), θ₁, θ₂, e_rcm (3)
  auto weights_at = [&](int tip_location) {
    v.prepare(s.step(tip_location));
    return VectorX(v.parameters().objective_weights);
  };
  VectorX expected = all;
  expected.tail<5>().setZero();  // before the body: the position only
  EXPECT_EQ(weights_at(0), expected);
  expected.tail<3>() = all.tail<3>();  // in the body: position and RCM
  EXPECT_EQ(weights_at(1), expected);
  EXPECT_EQ(weights_at(2), all);  // in the target tissue: every objective
  // The other methods weigh every objective at every step.
  IsoPredictor iso(s.spec);
  iso.prepare(s.step(0));
  EXPECT_EQ(iso.parameters().objective_weights, all);
  s.spec.virtual_method.objective_subset = ObjectiveSubset::all;
  VirtualPredictor every(s.spec);
  every.build_rows(s.objects, s.target);
  for (int o = 0; o < 2; ++o) every.objective_compliance(o).setZero(every.objective_rows(o).rows(), 2);
  every.prepare(s.step(0));
  EXPECT_EQ(every.parameters().objective_weights, all);
}

}  // namespace
}  // namespace isoneedle
