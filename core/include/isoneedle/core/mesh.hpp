#pragma once
/// The one mesh model: what readers produce, writers take and simulations are built from.
#include <string>

#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// A mesh as read from a file: vertices in file units (no unit is stored; a scenario declares it),
/// 0-based element indices, and the physical region (tag) of every element, 0 where the file gives none.
struct Mesh {
  Positions vertices;                ///< `#V by 3`, file units
  Tetrahedra tetrahedra;             ///< `#T by 4`
  Triangles triangles;               ///< `#F by 3`
  Edges edges;                       ///< `#E by 2`
  std::vector<int> tetrahedron_regions;  ///< `#T`
  std::vector<int> triangle_regions;     ///< `#F`
  std::vector<int> edge_regions;         ///< `#E`
  std::string source;                ///< where it came from (file name), for error messages
};

}  // namespace isoneedle
