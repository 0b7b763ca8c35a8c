#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <map>

#include "isoneedle/core/box_mesh.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle {
namespace {

double signed_volume(const Mesh& m, int t) {
  Mat3 d;
  for (int c = 0; c < 3; ++c) d.col(c) = (m.vertices.row(m.tetrahedra(t, c + 1)) - m.vertices.row(m.tetrahedra(t, 0))).transpose();
  return d.determinant() / 6.0;
}

TEST(BoxMesh, TetrahedraArePositiveAndFillTheBox) {
  const Mesh m = box_tetrahedra(Vec3(-1, 0, 2), Vec3(2, 1, 4), 3, 2, 4);
  EXPECT_EQ(m.vertices.rows(), 4 * 3 * 5);
  EXPECT_EQ(m.tetrahedra.rows(), 6 * 3 * 2 * 4);
  double volume = 0;
  for (int t = 0; t < m.tetrahedra.rows(); ++t) {
    const double v = signed_volume(m, t);
    EXPECT_GT(v, 0.0) << "tetrahedron " << t;
    volume += v;
  }
  EXPECT_NEAR(volume, 3.0 * 1.0 * 2.0, 1e-12);
}

TEST(BoxMesh, IsConformingEveryInteriorFaceIsSharedByTwoTetrahedra) {
  const Mesh m = box_tetrahedra(Vec3(0, 0, 0), Vec3(1, 1, 1), 2, 2, 2);
  std::map<std::array<int, 3>, int> faces;
  for (int t = 0; t < m.tetrahedra.rows(); ++t)
    for (int skip = 0; skip < 4; ++skip) {
      std::array<int, 3> f{};
      int q = 0;
      for (int c = 0; c < 4; ++c)
        if (c != skip) f[static_cast<std::size_t>(q++)] = m.tetrahedra(t, c);
      std::sort(f.begin(), f.end());
      ++faces[f];
    }
  int boundary = 0;
  for (const auto& [f, count] : faces) {
    EXPECT_LE(count, 2);
    boundary += count == 1;
  }
  EXPECT_EQ(boundary, 6 * 2 * 2 * 2);  // 6 sides, 2×2 squares each, 2 triangles per square
}

TEST(BoxMesh, RejectsEmptyBoxes) {
  EXPECT_THROW(box_tetrahedra(Vec3(0, 0, 0), Vec3(1, 0, 1), 1, 1, 1), InputError);
  EXPECT_THROW(box_tetrahedra(Vec3(0, 0, 0), Vec3(1, 1, 1), 0, 1, 1), InputError);
}

}  // namespace
}  // namespace isoneedle
