#pragma once
/// The one interface through which the compliance matrices are computed (CPU reference, Vulkan).
#include <string>

#include "isoneedle/core/sparse_factor.hpp"
#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// Computes, for one object with system matrix A = Pᵀ L D Lᵀ P (paper eq. (2), Algorithm 1 lines 3–4):
///   W   = H A⁻¹ Hᵀ      (`m by m`, m/N: compliance in constraint space, the Delassus operator)
///   W_O = H_O A⁻¹ Hᵀ    (`k by m`: isolated objective constraint compliance)
/// via X = L⁻¹ P Hᵀ, X_O = L⁻¹ P H_Oᵀ, W = Xᵀ D⁻¹ X, W_O = X_Oᵀ D⁻¹ X (docs/design.md §5.1).
/// The total W of a coupled problem is the sum over objects (paper eq. (2)).
class ComplianceBackend {
public:
  virtual ~ComplianceBackend() = default;
  /// Short name and device, e.g. "cpu (CHOLMOD)" or "vulkan (NVIDIA H100)".
  virtual std::string name() const = 0;
  /// Takes the factor of the current step. A factor with the same pattern as the previous one
  /// (same n, col_ptr, row_index, perm) reuses all symbolic data and device buffers.
  virtual void set_factor(const SparseFactor& factor) = 0;
  /// `H`: `m by n` constraint Jacobian; `H_O`: `k by n` objective selector (k may be 0).
  /// Writes `W` (m by m) and `W_O` (k by m). Requires set_factor() first.
  virtual void compute(const SparseMatrix& H, const SparseMatrix& H_O, MatrixX& W, MatrixX& W_O) = 0;
  /// The correction dx = A⁻¹ Hᵀ λ (Algorithm 1 line 17; `lambda`: m, N → `dx`: n) with the factor
  /// and the H of the last compute(), where this backend computes it faster than the object's own
  /// solver (the Vulkan backend, from the X = L⁻¹ P Hᵀ it holds on the device, for a large factor).
  /// Returns false, leaving `dx` alone, where it does not (the default): the caller then solves
  /// with the object's factor. Either way the same factor, so the same dx to rounding.
  virtual bool correction(const VectorX& /*lambda*/, VectorX& /*dx*/) { return false; }
};

}  // namespace isoneedle
