// The VTU frames of a run (see run_frames.hpp).
#include "run_frames.hpp"

#include <fmt/format.h>

#include <cmath>
#include <iterator>

#include "output_files.hpp"

namespace isoneedle::host::detail {
namespace {

// vtu/open_in_paraview.py: `paraview --script=vtu/open_in_paraview.py` opens every series beside
// it, coloured for reading (ParaView's paraview.simple API).
constexpr const char* paraview_script = R"PY(# Written by isoneedle run --vtu: paraview --script=THIS_FILE (from any folder).
# Opens every series beside this file: tissues coloured by von Mises stress (translucent), the skin,
# the needle as a tube coloured by bending stress, the planned path, and the markers (the target,
# kind 0, and the coupling points, coloured by the force on them). docs/outputs.md lists the fields.
import glob
import os

from paraview.simple import (ColorBy, GetActiveViewOrCreate, GetAnimationScene, GetColorTransferFunction,
                             PVDReader, Render, ResetCamera, Show, Tube)

here = os.path.dirname(os.path.abspath(__file__))
view = GetActiveViewOrCreate("RenderView")
for pvd in sorted(glob.glob(os.path.join(here, "*.pvd"))):
    name = os.path.splitext(os.path.basename(pvd))[0]
    if name == "run":  # the collection of all of them
        continue
    reader = PVDReader(registrationName=name, FileName=pvd)
    if name == "needle":
        tube = Tube(registrationName="needle tube", Input=reader)
        tube.Radius = 0.0007
        display = Show(tube, view)
        ColorBy(display, ("POINTS", "bending_stress"))
    elif name == "markers":
        display = Show(reader, view)
        display.SetRepresentationType("Points")
        display.PointSize = 10
        display.RenderPointsAsSpheres = 1
        ColorBy(display, ("POINTS", "force_magnitude"))
    elif name == "path":
        display = Show(reader, view)
        display.LineWidth = 2
        display.AmbientColor = display.DiffuseColor = [0.1, 0.4, 0.9]
    elif name == "skin":
        display = Show(reader, view)
        display.Opacity = 0.2
    else:  # a tissue
        display = Show(reader, view)
        display.Opacity = 0.35
        ColorBy(display, ("CELLS", "von_mises"))
        GetColorTransferFunction("von_mises").ApplyPreset("Viridis (matplotlib)", True)
        display.SetScalarBarVisibility(view, True)
GetAnimationScene().UpdateAnimationUsingDataTimeSteps()
ResetCamera(view)
Render(view)
)PY";

}  // namespace

VectorX needle_curvature(const Positions& nodes) {
  const Index n = nodes.rows();
  VectorX kappa = VectorX::Zero(n);
  for (Index i = 1; i + 1 < n; ++i) {
    const Vec3 a = (nodes.row(i) - nodes.row(i - 1)).transpose();
    const Vec3 b = (nodes.row(i + 1) - nodes.row(i)).transpose();
    const double length = 0.5 * (a.norm() + b.norm());
    if (length > 0) kappa[i] = std::atan2(a.cross(b).norm(), a.dot(b)) / length;
  }
  return kappa;
}

VtuPiece markers_piece(const Vec3& target, const Positions& coupling_points, const Positions& coupling_forces) {
  const Index n = coupling_points.rows();
  Positions points(n + 1, 3);
  points.row(0) = target.transpose();
  points.bottomRows(n) = coupling_points;
  VtuPiece piece = point_cloud_piece(points);
  MatrixX kind = MatrixX::Ones(n + 1, 1), force = MatrixX::Zero(n + 1, 3);
  kind(0, 0) = 0;
  if (coupling_forces.rows() == n) force.bottomRows(n) = coupling_forces;
  const MatrixX magnitude = force.rowwise().norm();
  piece.point_data.emplace_back("kind", std::move(kind));
  piece.point_data.emplace_back("force", std::move(force));
  piece.point_data.emplace_back("force_magnitude", magnitude);
  return piece;
}

RunFrames::RunFrames(const InsertionSimulation& simulation, std::filesystem::path dir) : m_dir(std::move(dir)) {
  const Scenario& scenario = simulation.scenario();
  for (std::size_t i = 0; i < simulation.tissue_count(); ++i)
    m_tissues.push_back(std::make_unique<VtuSeries>(m_dir, scenario.tissues[i].name));
  m_needle = std::make_unique<VtuSeries>(m_dir, "needle");
  m_markers = std::make_unique<VtuSeries>(m_dir, "markers");
  if (scenario.trajectory) m_path = std::make_unique<VtuSeries>(m_dir, "path");
  if (simulation.skin()) m_skin = std::make_unique<VtuSeries>(m_dir, "skin");
  write_file_atomically(m_dir / "open_in_paraview.py", paraview_script);
  write_collection();
}

void RunFrames::add(const InsertionSimulation& simulation, const StepReport& report) {
  const double time = report.time;
  for (std::size_t i = 0; i < simulation.tissue_count(); ++i) {
    const Mesh& mesh = simulation.tissue_mesh(i);
    m_tissues[i]->add_frame(time, tissue_piece(mesh.vertices, simulation.tissue(i).state().positions, mesh.tetrahedra,
                                               simulation.tissue_von_mises(i)));
  }
  const ObjectState& needle = simulation.needle().state();
  VtuPiece needle_frame = needle_piece(needle.positions, needle.orientations);
  const VectorX kappa = needle_curvature(needle.positions);
  const BeamSection& section = simulation.scenario().needle.parameters.section;
  needle_frame.point_data.emplace_back("curvature", MatrixX(kappa));
  // The beam's outer-fibre bending stress σ = E r κ (Pa).
  needle_frame.point_data.emplace_back("bending_stress", MatrixX(section.young_modulus * section.radius * kappa));
  m_needle->add_frame(time, needle_frame);
  m_markers->add_frame(time, markers_piece(report.target, simulation.coupling_points(), simulation.coupling_forces()));
  if (m_path) {
    const Positions path = simulation.current_path();
    VtuPiece piece;
    piece.points = path;
    piece.lines.resize(std::max<Index>(path.rows() - 1, 0), 2);
    for (Index i = 0; i + 1 < path.rows(); ++i) piece.lines.row(i) << static_cast<int>(i), static_cast<int>(i + 1);
    m_path->add_frame(time, piece);
  }
  if (m_skin) {
    VtuPiece skin;
    skin.points = simulation.skin()->state().positions;
    skin.triangles = simulation.skin_mesh()->triangles;
    skin.point_data.emplace_back("displacement", MatrixX(skin.points - simulation.skin_mesh()->vertices));
    m_skin->add_frame(time, skin);
  }
  m_times.push_back(time);
  write_collection();
}

void RunFrames::write_collection() const {
  std::vector<const VtuSeries*> parts;
  for (const auto& t : m_tissues) parts.push_back(t.get());
  for (const VtuSeries* s : {m_skin.get(), m_needle.get(), m_path.get(), m_markers.get()})
    if (s) parts.push_back(s);
  std::string out;
  auto it = std::back_inserter(out);
  out += "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\" byte_order=\"LittleEndian\">\n";
  out += "  <Collection>\n";
  for (std::size_t f = 0; f < m_times.size(); ++f)
    for (std::size_t p = 0; p < parts.size(); ++p)
      fmt::format_to(it, "    <DataSet timestep=\"{}\" group=\"\" part=\"{}\" name=\"{}\" file=\"{}\"/>\n", m_times[f], p,
                     xml_escape(parts[p]->name()), xml_escape(parts[p]->frame_file(static_cast<Index>(f))));
  out += "  </Collection>\n</VTKFile>\n";
  write_file_atomically(m_dir / "run.pvd", out);
}

}  // namespace isoneedle::host::detail
