#pragma once
// The compliance workload shared by the GPU tests and bench/bench_compliance: a liver mesh as a
// simulated object and random constraint rows of the shape the insertion produces (docs/design.md §4.4, §5).
#include <algorithm>
#include <memory>
#include <random>
#include <utility>
#include <vector>

#include "isoneedle/core/corotational_tetrahedra.hpp"
#include "isoneedle/host/cholmod_system_solver.hpp"

namespace isoneedle::test {

/// `mesh` (in mm) as a simulated object in m: corotational tetrahedra with E = 8 kPa, ν = 0.4,
/// ρ = 1000 kg/m³, the nodes in the lowest 10 % of its height fixed. No step is taken: call
/// compute_free_motion() to assemble and factorize A.
inline std::unique_ptr<host::SimulatedObject> liver_object(const Mesh& mesh, host::CholmodOptions options = {}) {
  ObjectState rest;
  rest.positions = mesh.vertices * 1e-3;
  std::vector<std::unique_ptr<ForceField>> fields;
  fields.push_back(std::make_unique<CorotationalTetrahedra>(rest.positions, mesh.tetrahedra,
                                                            TetrahedronMaterial{8e3, 0.4, 1000.0}));
  auto object = host::make_simulated_object("liver", rest, std::move(fields), ImplicitEulerParameters{}, options);
  const double z_min = rest.positions.col(2).minCoeff();
  const double z_max = rest.positions.col(2).maxCoeff();
  for (Index v = 0; v < rest.positions.rows(); ++v)
    if (rest.positions(v, 2) < z_min + 0.1 * (z_max - z_min)) object->system().fix_node(v);
  return object;
}

/// The tetrahedra of `tets` with at least one fixed node in `object`.
inline std::vector<Index> tetrahedra_with_fixed_node(const host::SimulatedObject& object, const Tetrahedra& tets) {
  std::vector<Index> out;
  for (Index t = 0; t < tets.rows(); ++t)
    for (int a = 0; a < 4; ++a)
      if (object.system().is_fixed(3 * tets(t, a))) {
        out.push_back(t);
        break;
      }
  return out;
}

/// `m` needle–tissue coupling rows over `n` DOFs: a random tetrahedron of `tets`, random
/// barycentric weights (sum 1) times a random unit direction, 12 nonzeros per row. If
/// `fixed_tets` is not empty, every fifth row sits on one of them (Dirichlet rows of A in reach).
inline SparseMatrix coupling_rows(const Tetrahedra& tets, Index n, int m, std::mt19937& rng,
                                  const std::vector<Index>& fixed_tets = {}) {
  std::uniform_int_distribution<Index> tet(0, tets.rows() - 1);
  std::uniform_real_distribution<double> u(0.05, 1.0);
  std::normal_distribution<double> g;
  Triplets trip;
  for (int r = 0; r < m; ++r) {
    Index t = tet(rng);
    if (r % 5 == 0 && !fixed_tets.empty())
      t = fixed_tets[std::uniform_int_distribution<std::size_t>(0, fixed_tets.size() - 1)(rng)];
    Vec3 dir(g(rng), g(rng), g(rng));
    dir.normalize();
    double w[4], sum = 0;
    for (double& x : w) sum += (x = u(rng));
    for (int a = 0; a < 4; ++a)
      for (int d = 0; d < 3; ++d) trip.emplace_back(r, 3 * tets(t, a) + d, w[a] / sum * dir[d]);
  }
  SparseMatrix H(m, n);
  H.setFromTriplets(trip.begin(), trip.end());
  return H;
}

/// `k` rows selecting distinct random DOFs of `n` (H_O = Ī_O, paper §III-C).
inline SparseMatrix selector(Index n, int k, std::mt19937& rng) {
  std::vector<Index> dofs(static_cast<std::size_t>(n));
  for (Index i = 0; i < n; ++i) dofs[static_cast<std::size_t>(i)] = i;
  std::shuffle(dofs.begin(), dofs.end(), rng);
  Triplets trip;
  for (int r = 0; r < k; ++r) trip.emplace_back(r, dofs[static_cast<std::size_t>(r)], 1.0);
  SparseMatrix H(k, n);
  H.setFromTriplets(trip.begin(), trip.end());
  return H;
}

}  // namespace isoneedle::test
