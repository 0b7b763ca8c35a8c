#include "isoneedle/core/box_mesh.hpp"

#include <array>
#include <string>

#include "isoneedle/core/error.hpp"

namespace isoneedle {

Mesh box_tetrahedra(const Vec3& lo, const Vec3& hi, int nx, int ny, int nz) {
  if (nx < 1 || ny < 1 || nz < 1) throw InputError("box mesh", "expected at least one cell per axis");
  if (!(lo.array() < hi.array()).all() || !lo.allFinite() || !hi.allFinite())
    throw InputError("box mesh", "expected finite corners with lo < hi on every axis");
  Mesh mesh;
  mesh.source = "box " + std::to_string(nx) + "x" + std::to_string(ny) + "x" + std::to_string(nz);
  const int vx = nx + 1, vy = ny + 1, vz = nz + 1;
  mesh.vertices.resize(vx * vy * vz, 3);
  auto id = [&](int i, int j, int k) { return i + vx * (j + vy * k); };
  for (int k = 0; k < vz; ++k)
    for (int j = 0; j < vy; ++j)
      for (int i = 0; i < vx; ++i) {
        const Vec3 t(double(i) / nx, double(j) / ny, double(k) / nz);
        mesh.vertices.row(id(i, j, k)) = (lo.array() + t.array() * (hi - lo).array()).matrix().transpose();
      }
  // The six monotone lattice paths from corner (0,0,0) to (1,1,1), one tetrahedron each.
  static constexpr std::array<std::array<int, 3>, 6> axis_orders{
      {{0, 1, 2}, {1, 2, 0}, {2, 0, 1}, {0, 2, 1}, {2, 1, 0}, {1, 0, 2}}};
  mesh.tetrahedra.resize(6 * nx * ny * nz, 4);
  int t = 0;
  for (int k = 0; k < nz; ++k)
    for (int j = 0; j < ny; ++j)
      for (int i = 0; i < nx; ++i)
        for (std::size_t o = 0; o < axis_orders.size(); ++o) {
          std::array<int, 3> c{i, j, k};
          std::array<int, 4> v{};
          v[0] = id(c[0], c[1], c[2]);
          for (int s = 0; s < 3; ++s) {
            ++c[static_cast<std::size_t>(axis_orders[o][static_cast<std::size_t>(s)])];
            v[static_cast<std::size_t>(s) + 1] = id(c[0], c[1], c[2]);
          }
          // Even permutations of the axes give positive volume; odd ones are flipped.
          if (o >= 3) std::swap(v[1], v[2]);
          for (int q = 0; q < 4; ++q) mesh.tetrahedra(t, q) = v[static_cast<std::size_t>(q)];
          ++t;
        }
  mesh.tetrahedron_regions.assign(static_cast<std::size_t>(t), 0);
  return mesh;
}

}  // namespace isoneedle
