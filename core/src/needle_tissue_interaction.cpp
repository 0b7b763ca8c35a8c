#include "isoneedle/core/needle_tissue_interaction.hpp"

#include <algorithm>
#include <array>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/collision/boundary_faces.hpp"
#include "isoneedle/core/collision/polyline.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {
namespace {

std::array<Vec3, 2> lateral(const Vec3& axis) {
  const auto [a, b] = orthonormal_complement(axis);
  return {a, b};
}

}  // namespace

std::string StepEvent::text() const {
  return kind == Kind::puncture ? "puncture " + object : "coupling point " + std::to_string(count) + " in " + object;
}

NeedleTissueInteraction::NeedleTissueInteraction(const InteractionLaw& law, std::optional<double> skin_puncture_force)
    : m_law(law), m_skin_puncture_force(skin_puncture_force) {
  const double offset = law.coupling_offset_or_default();
  if (!(offset >= 0 && offset <= law.constraint_spacing))
    throw InputError("interaction.coupling_offset", "expected a value in [0, constraint_spacing = " +
                                                        std::to_string(law.constraint_spacing) + "] m, got " +
                                                        std::to_string(offset));
}

void NeedleTissueInteraction::add_tissue(std::string name, int object, const Positions& positions, const Tetrahedra& tetrahedra) {
  auto t = std::make_unique<Tissue>();
  t->name = std::move(name);
  t->object = object;
  t->tetrahedra = tetrahedra;
  t->proximity = std::make_unique<SurfaceProximity>(positions, boundary_faces(positions, tetrahedra));
  t->locator = std::make_unique<TetrahedronLocator>(positions, tetrahedra);
  m_tissues.push_back(std::move(t));
}

void NeedleTissueInteraction::set_skin(int object, const Positions& positions, const Triangles& triangles) {
  m_skin = std::make_unique<Skin>();
  m_skin->object = object;
  m_skin->proximity = std::make_unique<SurfaceProximity>(positions, triangles);
}

void NeedleTissueInteraction::build_rows(const std::vector<SimulatedObject*>& objects, ConstraintRows& rows,
                                         InteractionRowCounts& counts) {
  const SimulatedObject& needle = *objects[0];
  rows.clear();
  m_contacts.clear();
  m_coupling_rows.clear();
  free_positions(needle, m_needle_free);
  const Positions& x = needle.state().positions;
  const Index tip_node = m_needle_free.rows() - 1;
  const PointOnNeedle tip_point{tip_node - 1, 1.0};
  const Vec3 tip_free = m_needle_free.row(tip_node).transpose();
  m_tip_axis = (x.row(tip_node) - x.row(tip_node - 1)).transpose().normalized();
  const Vec3 tip_axis = m_tip_axis;
  // Tip against a surface not yet punctured: unilateral contact g = n·(tip − q) ≥ 0.
  // Free positions feed proximity queries and rows: a non-finite one (a diverging free motion)
  // is named here, with its object and node, rather than deep in a query.
  auto check_finite = [&](const Positions& free, const std::string& name) {
    if (free.allFinite()) return;
    Index node = 0;
    while (node < free.rows() && free.row(node).allFinite()) ++node;
    throw NumericalError("object '" + name + "' has a non-finite free position (x + dx_free) at node " + std::to_string(node));
  };
  check_finite(m_needle_free, needle.name());
  auto contact = [&](SurfaceProximity& proximity, const Positions& free, int object, int surface_id) {
    proximity.update(free);
    const auto q = proximity.closest_point(tip_free, m_law.contact_distance + 0.05);
    if (!q || q->signed_distance > m_law.contact_distance) return;
    // Beyond the surface by more than a few mm: the tip is not at this surface (e.g. it passed it
    // elsewhere); no contact.
    if (q->signed_distance < -0.01) return;
    // The needle pushes along its axis: the contact normal is the tip axis (reversed), not the
    // normal of whichever face of the dimple is closest, which would push the tip sideways and
    // break the symmetry of a straight insertion.
    const Vec3 n = -tip_axis;
    PointOnTriangle p{q->triangle, q->barycentric, {}};
    for (int c = 0; c < 3; ++c) p.nodes[static_cast<std::size_t>(c)] = proximity.triangles()(q->triangle, c);
    const Index row = rows.add_point_pair_row(RowKind::unilateral, 0, tip_point, tip_free, object, p, q->point, n);
    m_contacts.push_back({row, surface_id, p});
    ++counts.contact_rows;
  };
  if (m_skin) {
    free_positions(*objects[static_cast<std::size_t>(m_skin->object)], m_skin->free);
    check_finite(m_skin->free, objects[static_cast<std::size_t>(m_skin->object)]->name());
    if (!m_skin->punctured) contact(*m_skin->proximity, m_skin->free, m_skin->object, -1);
  }
  for (std::size_t i = 0; i < m_tissues.size(); ++i) {
    Tissue& t = *m_tissues[i];
    const SimulatedObject& tissue = *objects[static_cast<std::size_t>(t.object)];
    free_positions(tissue, t.free);
    check_finite(t.free, tissue.name());
    if (!t.punctured) {
      if (!m_skin || m_skin->punctured) contact(*t.proximity, t.free, t.object, static_cast<int>(i));
      continue;
    }
    // Tip cutting: laterally, the tip follows the material point it is cutting into.
    if (t.tip_anchor) {
      const auto dirs = lateral(tip_axis);
      rows.add_point_coincidence_rows(0, tip_point, tip_free, t.object, *t.tip_anchor,
                                      tetrahedron_point_position(t.free, *t.tip_anchor), dirs);
      counts.tip_rows += 2;
    }
    // Shaft coupling points: the needle slides through them, 2 rows orthogonal to the needle.
    for (const PointInTetrahedron& c : t.couplings) {
      const std::size_t index = static_cast<std::size_t>(&c - t.couplings.data());
      const Vec3 p = tetrahedron_point_position(t.free, c);
      const PolylinePoint q = closest_point_on_polyline(m_needle_free, p);
      if (q.segment == tip_node - 1 && q.s >= 1.0 - 1e-9) continue;  // behind the tip: handled by the tip rows
      const Vec3 axis = (m_needle_free.row(q.segment + 1) - m_needle_free.row(q.segment)).transpose().normalized();
      const auto dirs = lateral(axis);
      CouplingRows& coupling = m_coupling_rows.emplace_back(CouplingRows{
          static_cast<int>(i), index,
          rows.add_point_coincidence_rows(0, PointOnNeedle{q.segment, q.s}, q.point, t.object, c, p, dirs), 2,
          {dirs[0], dirs[1], axis}});
      counts.shaft_rows += 2;
      if (m_law.friction > 0) {
        // Axial friction: the needle material point that faced the coupling point at the start of
        // the step may slip along the axis only once the axial force reaches the bound (Tresca:
        // a constant bound in N per coupling point; docs/constraints.md).
        const PolylinePoint q0 = closest_point_on_polyline(x, tetrahedron_point_position(tissue.state().positions, c));
        const PointOnNeedle start{q0.segment, q0.s};
        rows.add_point_pair_row(RowKind::friction, 0, start, needle_point_position(m_needle_free, start), t.object, c, p,
                                axis, -1, m_law.friction);
        coupling.count = 3;
        ++counts.shaft_rows;
      }
    }
  }
  if (m_skin && m_skin->entry) {
    const Vec3 p = triangle_point_position(m_skin->free, *m_skin->entry);
    const PolylinePoint q = closest_point_on_polyline(m_needle_free, p);
    const Vec3 axis = (m_needle_free.row(q.segment + 1) - m_needle_free.row(q.segment)).transpose().normalized();
    const auto dirs = lateral(axis);
    m_coupling_rows.push_back(CouplingRows{
        -1, 0, rows.add_point_coincidence_rows(0, PointOnNeedle{q.segment, q.s}, q.point, m_skin->object, *m_skin->entry, p, dirs),
        2, {dirs[0], dirs[1], axis}});
    counts.skin_rows += 2;
  }
}

void NeedleTissueInteraction::update(const std::vector<SimulatedObject*>& objects, const VectorX& lambda,
                                     InteractionUpdate& out) {
  auto event = [&](StepEvent::Kind kind, const std::string& object, int count = 0) {
    if (out.events) out.events->push_back(StepEvent{kind, object, count});
  };
  for (const auto& c : m_contacts) {
    const double force = lambda.size() > c.row ? lambda[c.row] : 0.0;
    out.contact_force = std::max(out.contact_force, force);
    const double threshold = c.surface < 0 && m_skin_puncture_force ? *m_skin_puncture_force : m_law.puncture_force;
    if (force < threshold) continue;
    if (c.surface < 0) {
      m_skin->punctured = true;
      m_skin->entry = c.point;
      event(StepEvent::Kind::puncture, "skin");
    } else {
      m_tissues[static_cast<std::size_t>(c.surface)]->punctured = true;
      event(StepEvent::Kind::puncture, m_tissues[static_cast<std::size_t>(c.surface)]->name);
    }
  }
  const Positions& needle = objects[0]->state().positions;
  const Vec3 tip = needle.row(needle.rows() - 1).transpose();
  for (auto& tp : m_tissues) {
    Tissue& t = *tp;
    if (!t.punctured) continue;
    const Positions& positions = objects[static_cast<std::size_t>(t.object)]->state().positions;
    t.locator->update(positions);
    const auto at_tip = t.locator->locate(tip, 1e-9);
    if (!at_tip) {
      t.tip_anchor.reset();
      continue;
    }
    auto material_point = [&](const auto& located) {
      PointInTetrahedron p{located.tetrahedron, located.barycentric, {}};
      for (int c = 0; c < 4; ++c) p.nodes[static_cast<std::size_t>(c)] = t.tetrahedra(located.tetrahedron, c);
      return p;
    };
    const PointInTetrahedron anchor = material_point(*at_tip);
    const double travel = t.tip_anchor ? (tip - tetrahedron_point_position(positions, *t.tip_anchor)).dot(m_tip_axis) : 0.0;
    t.travel_since_coupling += std::max(0.0, travel);
    if (t.couplings.empty() || t.travel_since_coupling >= m_law.constraint_spacing) {
      // The first point at the tip (entry); the next ones on the shaft, coupling_offset behind the
      // tip: a point at the tip would duplicate the tip rows (docs/constraints.md "Coupling offset").
      const double offset = m_law.coupling_offset_or_default();
      PointInTetrahedron placed = anchor;
      if (!t.couplings.empty() && offset > 0) {
        const Vec3 behind = point_at_arc_length(needle, polyline_length(needle) - offset).point;
        if (const auto at = t.locator->locate(behind, 1e-9)) placed = material_point(*at);  // else outside: at the tip
      }
      // Behind the tip by `offset`: the next point is due once the tip is `spacing` + `offset` past
      // this one's location, so that consecutive points stay `spacing` apart along the path.
      t.travel_since_coupling = t.couplings.empty() ? -offset : 0.0;
      t.couplings.push_back(placed);
      event(StepEvent::Kind::coupling_point, t.name, static_cast<int>(t.couplings.size()));
    }
    t.tip_anchor = anchor;
  }
}

int NeedleTissueInteraction::tip_location(int target_tissue) const {
  bool any_tissue = false;
  for (const auto& t : m_tissues) any_tissue |= t->punctured;
  const bool in_body = m_skin ? m_skin->punctured : any_tissue;
  const bool in_target = target_tissue >= 0 ? m_tissues.at(static_cast<std::size_t>(target_tissue))->punctured : any_tissue;
  return in_target ? 2 : in_body ? 1 : 0;
}

Positions NeedleTissueInteraction::coupling_points(const std::vector<SimulatedObject*>& objects) const {
  std::vector<Vec3> points;
  for (const auto& t : m_tissues)
    for (const auto& c : t->couplings)
      points.push_back(tetrahedron_point_position(objects[static_cast<std::size_t>(t->object)]->state().positions, c));
  if (m_skin && m_skin->entry)
    points.push_back(triangle_point_position(objects[static_cast<std::size_t>(m_skin->object)]->state().positions, *m_skin->entry));
  Positions out(static_cast<Index>(points.size()), 3);
  for (std::size_t k = 0; k < points.size(); ++k) out.row(static_cast<Index>(k)) = points[k].transpose();
  return out;
}

Positions NeedleTissueInteraction::coupling_forces(const VectorX& lambda) const {
  std::vector<Index> first_point;  // per tissue, its first coupling point's row in coupling_points()
  Index count = 0;
  for (const auto& t : m_tissues) {
    first_point.push_back(count);
    count += static_cast<Index>(t->couplings.size());
  }
  const Index skin_point = count;
  if (m_skin && m_skin->entry) ++count;
  Positions out = Positions::Zero(count, 3);
  for (const CouplingRows& c : m_coupling_rows) {
    const Index point = c.tissue < 0 ? skin_point : first_point[static_cast<std::size_t>(c.tissue)] + static_cast<Index>(c.index);
    if (point >= count) continue;
    for (int r = 0; r < c.count; ++r)
      if (c.first + r < lambda.size())
        out.row(point) -= lambda[c.first + r] * c.directions[static_cast<std::size_t>(r)].transpose();
  }
  return out;
}

void NeedleTissueInteraction::copy_state_from(const NeedleTissueInteraction& other) {
  if (&other == this) return;
  ISONEEDLE_ASSERT(other.m_tissues.size() == m_tissues.size() && (!m_skin || other.m_skin),
                   "copy_state_from: a different set of tissues, or a skin the source has not");
  for (std::size_t i = 0; i < m_tissues.size(); ++i) {
    Tissue& t = *m_tissues[i];
    const Tissue& u = *other.m_tissues[i];
    t.punctured = u.punctured;
    t.couplings = u.couplings;
    t.tip_anchor = u.tip_anchor;
    t.travel_since_coupling = u.travel_since_coupling;
  }
  if (m_skin) {
    m_skin->punctured = other.m_skin->punctured;
    m_skin->entry = other.m_skin->entry;
  }
}

}  // namespace isoneedle
