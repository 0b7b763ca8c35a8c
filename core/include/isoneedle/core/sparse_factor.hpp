#pragma once
/// A backend-neutral view of a sparse Cholesky factor, A = Pᵀ L D Lᵀ P.
#include <cstdint>
#include <vector>

#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// The factor of an SPD matrix A (n by n) as plain arrays, what compliance backends consume.
///
///  A = Pᵀ L D Lᵀ P, with P the fill-reducing permutation: (P v)_k = v[perm[k]].
///  `L` is lower triangular in compressed sparse columns, diagonal entry first in each column.
///  If `diagonal` is empty the factor is LLᵀ (D = I, L carries the square roots); otherwise L has a
///  unit diagonal (stored explicitly as 1) and `diagonal` holds D.
///  `parent` is the elimination tree of P A Pᵀ (parent[j] > j, or −1 for a root).
struct SparseFactor {
  int n = 0;
  std::vector<int> perm;        ///< `n`
  std::vector<int> col_ptr;     ///< `n+1`
  std::vector<int> row_index;   ///< `nnz(L)`
  std::vector<double> values;   ///< `nnz(L)`
  std::vector<double> diagonal; ///< `n` (LDLᵀ) or empty (LLᵀ)
  std::vector<int> parent;      ///< `n`
  /// Identity of the pattern (n, perm, col_ptr, row_index, parent) and of the values (values,
  /// diagonal), unique in the process: a producer that changes either gives it a new number
  /// (CholmodFactorization numbers every analysis and every numeric factorization). Backends then
  /// skip work for an unchanged factor without comparing arrays. 0 means "unknown": the consumer
  /// compares (or re-reads) everything.
  std::uint64_t pattern_epoch = 0;
  std::uint64_t values_epoch = 0;

  bool is_ldlt() const { return !diagonal.empty(); }
  Index nnz() const { return static_cast<Index>(values.size()); }
};

}  // namespace isoneedle
