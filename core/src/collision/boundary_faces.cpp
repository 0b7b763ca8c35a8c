#include "isoneedle/core/collision/boundary_faces.hpp"

#include <algorithm>
#include <array>
#include <string>

#include "isoneedle/core/error.hpp"

namespace isoneedle {

namespace {

// Local faces of a positively oriented tetrahedron, outward, the one at position i opposite vertex i.
constexpr std::array<std::array<int, 3>, 4> k_local_faces{{{1, 2, 3}, {0, 3, 2}, {0, 1, 3}, {0, 2, 1}}};

struct FaceRecord {
  std::array<int, 3> key;  // sorted node indices
  int tetrahedron;
  int local;
};

Triangles boundary_faces_impl(const Positions* positions, const Tetrahedra& tets,
                              std::vector<Index>* face_tetrahedron) {
  const Index nt = tets.rows();
  for (Index e = 0; e < nt; ++e) {
    for (int i = 0; i < 4; ++i) {
      if (tets(e, i) < 0 || (positions && tets(e, i) >= positions->rows()))
        throw InputError("tetrahedron " + std::to_string(e),
                         "node index " + std::to_string(tets(e, i)) + " out of range");
      for (int j = 0; j < i; ++j)
        if (tets(e, i) == tets(e, j))
          throw InputError("tetrahedron " + std::to_string(e), "repeats node " + std::to_string(tets(e, i)));
    }
  }
  std::vector<FaceRecord> faces;
  faces.reserve(static_cast<std::size_t>(4 * nt));
  for (Index e = 0; e < nt; ++e)
    for (int f = 0; f < 4; ++f) {
      std::array<int, 3> key{};
      for (int k = 0; k < 3; ++k) key[static_cast<std::size_t>(k)] = tets(e, k_local_faces[static_cast<std::size_t>(f)][static_cast<std::size_t>(k)]);
      std::sort(key.begin(), key.end());
      faces.push_back({key, static_cast<int>(e), f});
    }
  std::sort(faces.begin(), faces.end(), [](const FaceRecord& a, const FaceRecord& b) {
    if (a.key != b.key) return a.key < b.key;
    if (a.tetrahedron != b.tetrahedron) return a.tetrahedron < b.tetrahedron;
    return a.local < b.local;
  });
  std::vector<FaceRecord> boundary;
  for (std::size_t i = 0; i < faces.size();) {
    std::size_t j = i + 1;
    while (j < faces.size() && faces[j].key == faces[i].key) ++j;
    if (j - i == 1) {
      boundary.push_back(faces[i]);
    } else if (j - i > 2) {
      throw InputError("tetrahedra " + std::to_string(faces[i].tetrahedron) + ", " +
                           std::to_string(faces[i + 1].tetrahedron) + ", " + std::to_string(faces[i + 2].tetrahedron),
                       "face shared by more than two tetrahedra (non-manifold mesh)");
    }
    i = j;
  }
  std::sort(boundary.begin(), boundary.end(), [](const FaceRecord& a, const FaceRecord& b) {
    return a.tetrahedron < b.tetrahedron || (a.tetrahedron == b.tetrahedron && a.local < b.local);
  });
  Triangles out(static_cast<Index>(boundary.size()), 3);
  if (face_tetrahedron) face_tetrahedron->resize(boundary.size());
  for (std::size_t k = 0; k < boundary.size(); ++k) {
    const FaceRecord& r = boundary[k];
    const auto& lf = k_local_faces[static_cast<std::size_t>(r.local)];
    for (int c = 0; c < 3; ++c) out(static_cast<Index>(k), c) = tets(r.tetrahedron, lf[static_cast<std::size_t>(c)]);
    if (positions) {
      const auto x = [&](int c) -> Vec3 { return positions->row(tets(r.tetrahedron, c)).transpose(); };
      const double det = (x(1) - x(0)).dot((x(2) - x(0)).cross(x(3) - x(0)));
      if (det < 0.0) std::swap(out(static_cast<Index>(k), 1), out(static_cast<Index>(k), 2));
    }
    if (face_tetrahedron) (*face_tetrahedron)[k] = r.tetrahedron;
  }
  return out;
}

}  // namespace

Triangles boundary_faces(const Tetrahedra& tetrahedra, std::vector<Index>* boundary_face_tetrahedron) {
  return boundary_faces_impl(nullptr, tetrahedra, boundary_face_tetrahedron);
}

Triangles boundary_faces(const Positions& positions, const Tetrahedra& tetrahedra,
                         std::vector<Index>* boundary_face_tetrahedron) {
  return boundary_faces_impl(&positions, tetrahedra, boundary_face_tetrahedron);
}

}  // namespace isoneedle
