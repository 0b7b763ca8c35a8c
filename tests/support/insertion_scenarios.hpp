#pragma once
// Small insertion scenarios shared by the host tests: a mirror-symmetric gel block and a needle
// above the centre of its top face.
#include <array>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include "isoneedle/core/box_mesh.hpp"
#include "isoneedle/host/mesh_writer.hpp"
#include "isoneedle/host/scenario.hpp"

namespace isoneedle::host::test {

namespace fs = std::filesystem;

inline fs::path scratch_dir(const std::string& name) {
  const fs::path dir = fs::path(ISONEEDLE_BINARY_DIR) / "test_scratch" / "insertion" / name;
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

/// A box mesh that is mirror-symmetric about x = 0 and y = 0: one quadrant of Kuhn-subdivided
/// cells mirrored into the other three (orientation restored by a vertex swap), shared vertices
/// on the mirror planes merged. A straight insertion on the axis must then stay on the axis.
inline Mesh mirrored_block(double half_width, double depth, int cells_xy, int cells_z) {
  const Mesh q = box_tetrahedra(Vec3(0, 0, -depth), Vec3(half_width, half_width, 0), cells_xy, cells_xy, cells_z);
  Mesh m;
  std::map<std::array<long long, 3>, int> index;
  std::vector<Vec3> vertices;
  std::vector<Eigen::Vector4i> tets;
  for (int sx : {1, -1})
    for (int sy : {1, -1}) {
      std::vector<int> map(static_cast<std::size_t>(q.vertices.rows()));
      for (Index v = 0; v < q.vertices.rows(); ++v) {
        const Vec3 p(sx * q.vertices(v, 0), sy * q.vertices(v, 1), q.vertices(v, 2));
        const std::array<long long, 3> key{std::llround(p.x() * 1e6), std::llround(p.y() * 1e6), std::llround(p.z() * 1e6)};
        auto [it, inserted] = index.try_emplace(key, static_cast<int>(vertices.size()));
        if (inserted) vertices.push_back(p);
        map[static_cast<std::size_t>(v)] = it->second;
      }
      for (Index t = 0; t < q.tetrahedra.rows(); ++t) {
        Eigen::Vector4i e;
        for (int c = 0; c < 4; ++c) e[c] = map[static_cast<std::size_t>(q.tetrahedra(t, c))];
        if (sx * sy < 0) std::swap(e[1], e[2]);
        tets.push_back(e);
      }
    }
  m.vertices.resize(static_cast<Index>(vertices.size()), 3);
  for (std::size_t v = 0; v < vertices.size(); ++v) m.vertices.row(static_cast<Index>(v)) = vertices[v].transpose();
  m.tetrahedra.resize(static_cast<Index>(tets.size()), 4);
  for (std::size_t t = 0; t < tets.size(); ++t) m.tetrahedra.row(static_cast<Index>(t)) = tets[t].transpose();
  m.tetrahedron_regions.assign(tets.size(), 0);
  return m;
}

/// A 40 mm gel cube (8³ cells, file in mm, x,y ∈ [−20, 20], z ∈ [−40, 0]) with a needle 2 mm above
/// the centre of its top face, pushed 20 mm down at 10 mm/s. The bottom face is fixed.
inline Scenario block_scenario(const fs::path& dir, const Quat& rotation = Quat::Identity(), const Vec3& offset = Vec3::Zero()) {
  const Mesh block = mirrored_block(20, 40, 4, 8);
  const fs::path file = dir / "block.msh";
  if (!fs::exists(file)) write_mesh(file, block, false);
  Scenario s;
  s.name = "block";
  s.source = dir / "block.jsonc";
  s.duration = 2.4;
  s.integration.gravity = rotation * Vec3(0, 0, -9.81);
  TissueSpec t;
  t.name = "gel";
  t.mesh.file = file;
  t.mesh.unit = 1e-3;
  t.mesh.rotation = rotation;
  t.material = {15e3, 0.45, 1000.0};
  t.fixed.kind = NodeSelector::Kind::nodes;
  for (Index v = 0; v < block.vertices.rows(); ++v)
    if (block.vertices(v, 2) == -40.0) t.fixed.nodes.push_back(v);
  s.tissues.push_back(t);
  s.needle.base = rotation * (Vec3(0, 0, 0.152) + offset);
  s.needle.direction = rotation * Vec3(0, 0, -1);
  s.robot.insertion_speed = 0.01;
  s.robot.insertion_depth = 0.02;
  s.robot.start_time = 0.0;
  s.interaction.puncture_force = 0.3;
  s.interaction.constraint_spacing = 0.004;
  TrajectorySpec tr;
  tr.points = {rotation * (Vec3(0, 0, 0) + offset), rotation * (Vec3(0, 0, -0.02) + offset)};
  s.trajectory = tr;
  return s;
}

/// The block scenario with a controller: the target is 12 mm deep, `lateral` m off the axis so the
/// angles are not at their non-differentiable zero, carried by the gel (a material point).
inline Scenario controlled_block_scenario(const fs::path& dir, ControlMethod method, double lateral = 0.6e-3) {
  Scenario s = block_scenario(dir);
  s.control.method = method;
  s.trajectory->points = {Vec3(0, 0, 0), Vec3(lateral, 0, -0.012)};
  s.trajectory->target_speed = 0;
  s.trajectory->target_tissue = "gel";
  return s;
}

}  // namespace isoneedle::host::test
