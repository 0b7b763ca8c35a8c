#include "isoneedle/host/foundation_demo.hpp"

#include <fmt/format.h>

#include <chrono>
#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <numbers>

#include "isoneedle/core/box_mesh.hpp"
#include "isoneedle/core/corotational_tetrahedra.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/core/needle.hpp"
#include "isoneedle/host/cholmod_system_solver.hpp"
#include "isoneedle/host/vtu_series.hpp"
#include "output_files.hpp"

namespace isoneedle::host {
namespace {

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace

nlohmann::json run_foundation_demo(const std::filesystem::path& out_dir, const FoundationDemoOptions& options) {
  if (!(options.duration > 0.0) || !std::isfinite(options.duration))
    throw InputError("--duration", "expected a positive number of seconds");
  detail::create_output_folder(out_dir);

  ImplicitEulerParameters integration;  // h = 0.02 s, gravity −z
  const int steps = static_cast<int>(std::lround(options.duration / integration.time_step));

  // Needle: the paper's 13-edge steel needle, clamped at its base, horizontal along +x.
  const NeedleParameters needle_parameters;
  ObjectState needle_rest = straight_needle_state(Vec3::Zero(), Vec3::UnitX(), needle_parameters);
  std::vector<std::unique_ptr<ForceField>> needle_fields;
  needle_fields.push_back(std::make_unique<CorotationalBeams>(needle_beams(needle_rest, needle_parameters)));
  SimulatedObject needle("needle", needle_rest, std::move(needle_fields), integration, std::make_unique<CholmodSystemSolver>());
  needle.system().fix_node(0);

  // Tissue: a 60 × 40 × 40 mm gel block (E = 10 kPa, ν = 0, ρ = 1000 kg/m³), base fixed.
  const double H = 0.04;
  const Mesh block = box_tetrahedra(Vec3(0, 0, 0), Vec3(0.06, 0.04, H), 6, 4, 4);
  const TetrahedronMaterial gel{10e3, 0.0, 1000.0};
  ObjectState tissue_rest;
  tissue_rest.positions = block.vertices;
  auto tets = std::make_unique<CorotationalTetrahedra>(block.vertices, block.tetrahedra, gel);
  const CorotationalTetrahedra& tetrahedra = *tets;
  std::vector<std::unique_ptr<ForceField>> tissue_fields;
  tissue_fields.push_back(std::move(tets));
  SimulatedObject tissue("tissue", tissue_rest, std::move(tissue_fields), integration, std::make_unique<CholmodSystemSolver>());
  Index top_center = 0;
  for (Index v = 0; v < block.vertices.rows(); ++v) {
    if (block.vertices(v, 2) == 0.0) tissue.system().fix_node(v);
    if ((block.vertices.row(v) - Eigen::RowVector3d(0.03, 0.02, H)).norm() < 1e-9) top_center = v;
  }

  // Static references.
  const BeamSection& s = needle_parameters.section;
  const double area = std::numbers::pi * s.radius * s.radius;
  const double inertia = std::numbers::pi * std::pow(s.radius, 4) / 4.0;
  const double shear_modulus = s.young_modulus / (2.0 * (1.0 + s.poisson_ratio));
  const double kappa = 6.0 * (1.0 + s.poisson_ratio) / (7.0 + 6.0 * s.poisson_ratio);
  const double q = s.density * area * 9.81;
  const double L = needle_parameters.length;
  const double needle_reference =
      q * std::pow(L, 4) / (8.0 * s.young_modulus * inertia) + q * L * L / (2.0 * kappa * shear_modulus * area);
  const double tissue_reference = gel.density * 9.81 * H * H / (2.0 * gel.young_modulus);

  std::ofstream needle_csv = detail::open_output_file(out_dir / "needle.csv");
  std::ofstream tissue_csv = detail::open_output_file(out_dir / "tissue.csv");
  needle_csv << "time_s,tip_x_m,tip_y_m,tip_z_m,tip_deflection_mm,kinetic_energy_J,potential_energy_J,step_ms\n";
  tissue_csv << "time_s,top_settlement_mm,max_displacement_mm,mean_von_mises_Pa,kinetic_energy_J,step_ms\n";

  std::unique_ptr<VtuSeries> tissue_frames, needle_frames;
  if (options.write_frames) {
    tissue_frames = std::make_unique<VtuSeries>(out_dir / "vtu", "tissue");
    needle_frames = std::make_unique<VtuSeries>(out_dir / "vtu", "needle");
  }
  const Index tip = needle.state().node_count() - 1;
  double needle_time = 0.0, tissue_time = 0.0;
  for (int k = 1; k <= steps; ++k) {
    const double t = k * integration.time_step;
    auto t0 = std::chrono::steady_clock::now();
    needle.compute_free_motion();
    needle.finish_step();
    const double needle_ms = 1e3 * seconds_since(t0);
    t0 = std::chrono::steady_clock::now();
    tissue.compute_free_motion();
    tissue.finish_step();
    const double tissue_ms = 1e3 * seconds_since(t0);
    needle_time += needle_ms;
    tissue_time += tissue_ms;

    const Vec3 tip_position = needle.state().positions.row(tip).transpose();
    needle_csv << fmt::format("{:.4f},{:.9e},{:.9e},{:.9e},{:.6f},{:.6e},{:.6e},{:.3f}\n", t, tip_position.x(),
                              tip_position.y(), tip_position.z(), -1e3 * tip_position.z(),
                              needle.system().kinetic_energy(needle.state()),
                              needle.system().potential_energy(needle.state()), needle_ms);
    const Positions displacement = tissue.state().positions - block.vertices;
    const VectorX von_mises = tetrahedra.element_von_mises(tissue.state());
    tissue_csv << fmt::format("{:.4f},{:.6f},{:.6f},{:.6e},{:.6e},{:.3f}\n", t, -1e3 * displacement(top_center, 2),
                              1e3 * displacement.rowwise().norm().maxCoeff(), von_mises.mean(),
                              tissue.system().kinetic_energy(tissue.state()), tissue_ms);
    if (tissue_frames) {
      tissue_frames->add_frame(t, tissue_piece(block.vertices, tissue.state().positions, block.tetrahedra, von_mises));
      needle_frames->add_frame(t, needle_piece(needle.state().positions, needle.state().orientations));
    }
  }

  const double needle_deflection = -needle.state().positions(tip, 2);
  const double tissue_settlement = -(tissue.state().positions(top_center, 2) - block.vertices(top_center, 2));
  nlohmann::json summary = {
      {"duration_s", steps * integration.time_step},
      {"steps", steps},
      {"time_step_s", integration.time_step},
      {"needle",
       {{"nodes", needle.state().node_count()},
        {"tip_deflection_mm", 1e3 * needle_deflection},
        {"reference_static_deflection_mm", 1e3 * needle_reference},
        {"relative_difference", needle_deflection / needle_reference - 1.0},
        {"reference", "Timoshenko cantilever under own weight: qL^4/8EI + qL^2/2kGA"},
        {"mean_step_ms", needle_time / steps}}},
      {"tissue",
       {{"vertices", block.vertices.rows()},
        {"tetrahedra", block.tetrahedra.rows()},
        {"top_settlement_mm", 1e3 * tissue_settlement},
        {"reference_static_settlement_mm", 1e3 * tissue_reference},
        {"relative_difference", tissue_settlement / tissue_reference - 1.0},
        {"reference", "uniaxial bar under own weight (nu = 0): rho g H^2 / 2E"},
        {"mean_step_ms", tissue_time / steps}}},
      {"blas", blas_vendor()},
  };
  std::ofstream(out_dir / "summary.json") << summary.dump(2) << '\n';
  return summary;
}

}  // namespace isoneedle::host
