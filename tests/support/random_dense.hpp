#pragma once
// Random dense matrices for the core tests (draws from the test's seeded generator).
#include <cmath>
#include <random>

#include <Eigen/QR>

#include "isoneedle/core/types.hpp"

namespace isoneedle::test {

/// `r by c`, entries uniform in [−1, 1].
inline MatrixX random_matrix(Index r, Index c, std::mt19937& rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  MatrixX m(r, c);
  for (Index i = 0; i < r; ++i)
    for (Index j = 0; j < c; ++j) m(i, j) = u(rng);
  return m;
}

/// Random SPD `m by m` matrix with eigenvalues in [lo, hi] (log-uniform), random orthogonal eigenvectors.
inline MatrixX random_spd(Index m, std::mt19937& rng, double lo = 0.1, double hi = 1.0) {
  const MatrixX Q = random_matrix(m, m, rng).householderQr().householderQ();
  std::uniform_real_distribution<double> u(std::log(lo), std::log(hi));
  VectorX e(m);
  for (Index i = 0; i < m; ++i) e[i] = std::exp(u(rng));
  const MatrixX W = Q * e.asDiagonal() * Q.transpose();
  return 0.5 * (W + W.transpose());
}

}  // namespace isoneedle::test
