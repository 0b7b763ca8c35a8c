#include "isoneedle/core/sparse_factor.hpp"

#include <string>

#include "isoneedle/core/error.hpp"

namespace isoneedle {

std::vector<int> validate_factor_pattern(const SparseFactor& f) {
  auto bad = [](const std::string& what) { throw InputError("SparseFactor", what); };
  const int n = f.n;
  if (n < 0) bad("n = " + std::to_string(n) + ", expected ≥ 0");
  const auto un = static_cast<std::size_t>(n);
  if (f.perm.size() != un) bad("perm has " + std::to_string(f.perm.size()) + " entries, expected n = " + std::to_string(n));
  if (f.parent.size() != un) bad("parent has " + std::to_string(f.parent.size()) + " entries, expected n = " + std::to_string(n));
  if (f.col_ptr.size() != un + 1) bad("col_ptr has " + std::to_string(f.col_ptr.size()) + " entries, expected n+1");
  if (f.row_index.size() != f.values.size()) bad("row_index and values differ in length");
  if (f.col_ptr.front() != 0 || static_cast<std::size_t>(f.col_ptr.back()) != f.values.size())
    bad("col_ptr must start at 0 and end at nnz = " + std::to_string(f.values.size()));
  if (!f.diagonal.empty() && f.diagonal.size() != un) bad("diagonal must be empty (LLᵀ) or have n entries");
  for (int j = 0; j < n; ++j) {
    const int b = f.col_ptr[static_cast<std::size_t>(j)], e = f.col_ptr[static_cast<std::size_t>(j) + 1];
    if (e <= b || b < 0 || static_cast<std::size_t>(e) > f.values.size() || f.row_index[static_cast<std::size_t>(b)] != j)
      bad("column " + std::to_string(j) + " of L does not start with its diagonal");
    for (int p = b + 1; p < e; ++p) {
      const int r = f.row_index[static_cast<std::size_t>(p)];
      if (r <= f.row_index[static_cast<std::size_t>(p) - 1] || r >= n)
        bad("column " + std::to_string(j) + " of L: row " + std::to_string(r) +
            " is not below the previous one and < n (rows must ascend below the diagonal)");
    }
    const int parent = e - b > 1 ? f.row_index[static_cast<std::size_t>(b) + 1] : -1;
    if (f.parent[static_cast<std::size_t>(j)] != parent)
      bad("parent[" + std::to_string(j) + "] = " + std::to_string(f.parent[static_cast<std::size_t>(j)]) +
          ", expected the first off-diagonal row of column " + std::to_string(j) + " of L (" + std::to_string(parent) + ")");
  }
  // The elimination-tree property, parent by parent: mark the rows of column p, check its children.
  std::vector<int> child_ptr(un + 1, 0), children(un), mark(un, -1);
  for (int j = 0; j < n; ++j)
    if (f.parent[static_cast<std::size_t>(j)] >= 0) ++child_ptr[static_cast<std::size_t>(f.parent[static_cast<std::size_t>(j)]) + 1];
  for (std::size_t p = 0; p < un; ++p) child_ptr[p + 1] += child_ptr[p];
  std::vector<int> fill(child_ptr.begin(), child_ptr.end() - 1);
  for (int j = 0; j < n; ++j)
    if (f.parent[static_cast<std::size_t>(j)] >= 0) children[static_cast<std::size_t>(fill[static_cast<std::size_t>(f.parent[static_cast<std::size_t>(j)])]++)] = j;
  for (int p = 0; p < n; ++p) {
    for (int q = f.col_ptr[static_cast<std::size_t>(p)]; q < f.col_ptr[static_cast<std::size_t>(p) + 1]; ++q)
      mark[static_cast<std::size_t>(f.row_index[static_cast<std::size_t>(q)])] = p;
    for (int c = child_ptr[static_cast<std::size_t>(p)]; c < child_ptr[static_cast<std::size_t>(p) + 1]; ++c) {
      const int j = children[static_cast<std::size_t>(c)];
      for (int q = f.col_ptr[static_cast<std::size_t>(j)] + 2; q < f.col_ptr[static_cast<std::size_t>(j) + 1]; ++q)
        if (mark[static_cast<std::size_t>(f.row_index[static_cast<std::size_t>(q)])] != p)
          bad("the pattern of L violates the elimination-tree property: row " +
              std::to_string(f.row_index[static_cast<std::size_t>(q)]) + " of column " + std::to_string(j) +
              " is missing from its parent column " + std::to_string(p));
    }
  }
  std::vector<int> inverse(un, -1);
  for (int k = 0; k < n; ++k) {
    const int p = f.perm[static_cast<std::size_t>(k)];
    if (p < 0 || p >= n || inverse[static_cast<std::size_t>(p)] != -1)
      bad("perm is not a permutation of 0..n-1 (entry " + std::to_string(k) + " = " + std::to_string(p) + ")");
    inverse[static_cast<std::size_t>(p)] = k;
  }
  return inverse;
}

}  // namespace isoneedle
