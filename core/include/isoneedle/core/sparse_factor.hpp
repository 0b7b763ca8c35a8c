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

/// The one validation of a factor's pattern, shared by every backend: sizes (perm and parent `n`,
/// col_ptr `n+1` from 0 to nnz, row_index and values nnz, diagonal empty or `n`), each column of L
/// starting with its diagonal with rows ascending below it and < n, parent[j] its first
/// off-diagonal row (or −1), the elimination-tree property (the rows of column j below parent(j)
/// are rows of column parent(j): every row of a column is an ancestor of it, so x = L⁻¹ b is zero
/// off the tree reach of b), and perm a permutation of 0..n−1. Returns P⁻¹ (inverse[perm[k]] = k).
/// Throws InputError (where "SparseFactor") naming the first violation and its column or entry.
/// O(nnz): call it when the pattern is new (SparseFactor::pattern_epoch), not every step.
std::vector<int> validate_factor_pattern(const SparseFactor& factor);

}  // namespace isoneedle
