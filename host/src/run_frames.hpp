#pragma once
// The VTU frames of a run (docs/outputs.md "VTU frames"): one series per object, the path and the
// markers, and one collection `vtu/run.pvd` that holds them all, for ParaView in one file.
#include <filesystem>
#include <memory>
#include <vector>

#include "isoneedle/host/insertion_simulation.hpp"
#include "isoneedle/host/vtu_series.hpp"

namespace isoneedle::host::detail {

/// Curvature κ at each needle node (1/m): the turning angle between the two elements that meet
/// there over their mean length; 0 at the base and the tip. `nodes` is `#N by 3`.
VectorX needle_curvature(const Positions& nodes);

/// The markers of a frame: the target (row 0, kind 0) then the coupling points (kind 1), with point
/// data "kind", "force" (N, what the needle exerts on the tissue; 0 at the target) and
/// "force_magnitude" (N). Never empty: the target always exists (the tip without a trajectory).
VtuPiece markers_piece(const Vec3& target, const Positions& coupling_points, const Positions& coupling_forces);

class RunFrames {
public:
  /// Creates `dir` with a series per tissue, the needle, the markers, the path (with a trajectory)
  /// and the skin (with one); object names are the caller's to check (check_output_name).
  RunFrames(const InsertionSimulation& simulation, std::filesystem::path dir);
  /// Writes one frame of every series at the simulation's state after `report`, and rewrites
  /// run.pvd.
  void add(const InsertionSimulation& simulation, const StepReport& report);

private:
  void write_collection() const;

  std::filesystem::path m_dir;
  std::vector<std::unique_ptr<VtuSeries>> m_tissues;
  std::unique_ptr<VtuSeries> m_needle, m_markers, m_path, m_skin;
  std::vector<double> m_times;
};

}  // namespace isoneedle::host::detail
