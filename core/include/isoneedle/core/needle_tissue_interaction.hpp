#pragma once
/// The needle–tissue interaction of a step (paper §II; docs/constraints.md, docs/design.md §4.4):
/// the constraint rows built from the free positions (Algorithm 1 line 2) — the tip's contact with a
/// surface not yet punctured, the tip cutting into a punctured tissue, the shaft's coupling points
/// and the skin's entry point — and, after the constraint solve, puncture, tip anchoring and new
/// coupling points from λ.
#include <array>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "isoneedle/core/collision/surface_proximity.hpp"
#include "isoneedle/core/collision/tetrahedron_locator.hpp"
#include "isoneedle/core/constraint_rows.hpp"
#include "isoneedle/core/mesh.hpp"
#include "isoneedle/core/simulated_object.hpp"

namespace isoneedle {

/// Needle–tissue interaction laws (docs/design.md §4.4, docs/constraints.md).
struct InteractionLaw {
  double constraint_spacing = 0.01;  ///< m of tip travel between shaft coupling points (paper: 10 mm)
  /// m behind the tip, along the needle, where a coupling point after the first is laid (in
  /// [0, constraint_spacing]; 0: at the tip; empty: constraint_spacing / 2). A point at the tip
  /// would duplicate the tip rows (docs/constraints.md "Coupling offset").
  std::optional<double> coupling_offset;
  double coupling_offset_or_default() const { return coupling_offset.value_or(constraint_spacing / 2); }
  double puncture_force = 1.0;       ///< N: the tip contact force at which the surface is punctured
  double friction = 0.0;             ///< N: axial friction bound per coupling point (Tresca; 0: none)
  double contact_distance = 0.002;   ///< m: tip–surface proximity that activates the contact row
};

/// How many rows of each kind a step has (StepReport's counters).
struct InteractionRowCounts {
  int contact_rows = 0, tip_rows = 0, shaft_rows = 0, skin_rows = 0;
};

/// Something that happened to the needle's interaction in a step.
struct StepEvent {
  enum class Kind {
    puncture,        ///< the tip punctured `object`'s surface ("skin" or a tissue's name)
    coupling_point,  ///< coupling point number `count` (1-based) was laid in tissue `object`
  };
  Kind kind = Kind::puncture;
  std::string object;
  int count = 0;
  /// "puncture skin", "coupling point 3 in liver": the text of logs, steps' JSON and Python.
  std::string text() const;
  bool operator==(const StepEvent&) const = default;
};

/// What the interaction did after a constraint solve.
struct InteractionUpdate {
  double contact_force = 0;                ///< N, largest λ of the puncture-contact rows
  std::vector<StepEvent>* events = nullptr;  ///< appended to
};

/// The interaction of one needle (object 0) with tissues and an optional skin, by object index.
/// Its state (puncture flags, coupling points, tip anchors, the skin entry) is the part of a
/// scene's state that is not in the objects (copy_state_from).
class NeedleTissueInteraction {
public:
  /// `skin_puncture_force`: N for the skin's contact (empty: law.puncture_force). InputError for a
  /// coupling_offset outside [0, constraint_spacing].
  explicit NeedleTissueInteraction(const InteractionLaw& law, std::optional<double> skin_puncture_force = {});

  /// A tissue (object index `object`, tetrahedra `tetrahedra` over its rest `positions`, m):
  /// its boundary surface, proximity and locator are built here. Tissues are numbered 0, 1, … in
  /// the order they are added.
  void add_tissue(std::string name, int object, const Positions& positions, const Tetrahedra& tetrahedra);
  /// The skin (triangles over its rest `positions`, m).
  void set_skin(int object, const Positions& positions, const Triangles& triangles);

  /// Algorithm 1 line 2: clears `rows` and adds this step's interaction rows from the objects'
  /// start-of-step states and free motions (`objects[o]`, the needle first). Counts into `counts`.
  void build_rows(const std::vector<SimulatedObject*>& objects, ConstraintRows& rows, InteractionRowCounts& counts);
  /// After the solve (`lambda`, `m`) and the correction: puncture of the surfaces whose contact
  /// force reached the law's threshold, the tip's anchor in each punctured tissue, a new coupling
  /// point every constraint_spacing of tip travel (the first at the tip, the next ones on the shaft,
  /// coupling_offset behind the tip).
  void update(const std::vector<SimulatedObject*>& objects, const VectorX& lambda, InteractionUpdate& out);

  /// Where the tip is: 0 outside the body (skin, or without a skin every tissue, unpunctured), 1
  /// in the body, 2 in tissue `target_tissue` (−1: in any tissue).
  int tip_location(int target_tissue) const;

  std::size_t tissue_count() const { return m_tissues.size(); }
  const std::string& tissue_name(std::size_t i) const { return m_tissues.at(i)->name; }
  bool tissue_punctured(std::size_t i) const { return m_tissues.at(i)->punctured; }
  bool has_skin() const { return m_skin != nullptr; }
  bool skin_punctured() const { return m_skin && m_skin->punctured; }
  /// Coupling points (world, m) of every tissue and the skin's entry point, at the objects' positions.
  Positions coupling_points(const std::vector<SimulatedObject*>& objects) const;
  /// The force the needle exerts on the tissue at each coupling point (N, world; rows as in
  /// coupling_points()): −Σ λ_r n_r over the point's rows of the last build_rows (lateral rows and
  /// the friction row), `lambda` being that step's solution. Zero for a point without rows (behind
  /// the tip, or placed after the rows were built).
  Positions coupling_forces(const VectorX& lambda) const;
  /// A locator over tissue i's tetrahedra (at its rest positions until the tissue is punctured).
  const TetrahedronLocator& tissue_locator(std::size_t i) const { return *m_tissues.at(i)->locator; }

  /// Copies the state (not the geometry) of `other`, which must have the same tissues and, if this
  /// has a skin, a skin (ContractViolation otherwise); a skin `other` has and this has not (the
  /// small replica) is left out.
  void copy_state_from(const NeedleTissueInteraction& other);

private:
  struct Tissue {
    std::string name;
    int object = 0;
    Tetrahedra tetrahedra;
    std::unique_ptr<SurfaceProximity> proximity;
    std::unique_ptr<TetrahedronLocator> locator;
    bool punctured = false;
    std::vector<PointInTetrahedron> couplings;
    std::optional<PointInTetrahedron> tip_anchor;  // material point at the tip, start of step
    double travel_since_coupling = 0;
    Positions free;  // scratch
  };
  struct Skin {
    int object = 0;
    std::unique_ptr<SurfaceProximity> proximity;
    bool punctured = false;
    std::optional<PointOnTriangle> entry;
    Positions free;  // scratch
  };
  // The rows of one coupling point in this step (coupling_forces): the point (tissue i's coupling
  // `index`, or tissue −1: the skin's entry), the first row, their count, each one's direction on
  // the needle side.
  struct CouplingRows {
    int tissue = -1;
    std::size_t index = 0;
    Index first = 0;
    int count = 0;
    std::array<Vec3, 3> directions{};
  };
  // A contact row of this step: (row, surface: −1 skin, i tissue i, triangle point).
  struct ContactRow {
    Index row;
    int surface;
    PointOnTriangle point;
  };

  InteractionLaw m_law;
  std::optional<double> m_skin_puncture_force;
  std::vector<std::unique_ptr<Tissue>> m_tissues;
  std::unique_ptr<Skin> m_skin;
  std::vector<ContactRow> m_contacts;
  std::vector<CouplingRows> m_coupling_rows;  // in coupling_points() order
  Positions m_needle_free;  // scratch
  Vec3 m_tip_axis = Vec3::UnitZ();  // the tip element's axis at the start of the step (build_rows)
};

}  // namespace isoneedle
