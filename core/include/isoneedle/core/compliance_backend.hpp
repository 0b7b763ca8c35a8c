#pragma once
/// The one interface through which the compliance matrices are computed (CPU reference, Vulkan).
#include <span>
#include <string>

#include "isoneedle/core/sparse_factor.hpp"
#include "isoneedle/core/types.hpp"

namespace isoneedle {

class ComplianceBackend;

/// One object's share of a step's compliance (Algorithm 1 lines 3–4): its backend, whose factor is
/// set (set_factor()), its rows `H` (m by n) and objective selector `H_O` (k by n, k may be 0), and
/// where W (m by m) and W_O (k by m) go. The pointers are the caller's and must outlive the call.
struct ComplianceJob {
  ComplianceBackend* backend = nullptr;
  const SparseMatrix* H = nullptr;
  const SparseMatrix* H_O = nullptr;
  MatrixX* W = nullptr;
  MatrixX* W_O = nullptr;
};

/// One object's correction for begin_corrections(): its backend (after its compute()), its λ, and
/// whether the backend took it (written by begin_corrections()). `object` is the caller's tag.
struct CorrectionJob {
  ComplianceBackend* backend = nullptr;
  const VectorX* lambda = nullptr;
  int object = -1;
  bool begun = false;
};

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
  /// In two halves, so that the caller's other work runs while the device computes:
  /// begin_correction() starts it and returns true where this backend takes it (false, the
  /// default: the caller solves with the object's factor); finish_correction(), after a begin that
  /// returned true, waits for it and writes `dx`, or returns false, leaving `dx` alone, where the
  /// backend gave it up (a failed device): the caller then solves. Either way the same factor, so
  /// the same dx to rounding. A begun correction that is never finished is waited for by the
  /// backend's next call.
  virtual bool begin_correction(const VectorX& /*lambda*/) { return false; }
  virtual bool finish_correction(VectorX& /*dx*/) { return false; }
  /// Both halves at once: true with `dx` written where the backend computed it.
  bool correction(const VectorX& lambda, VectorX& dx) { return begin_correction(lambda) && finish_correction(dx); }
  /// begin_correction() of every job (each on its own backend, every one with this backend's
  /// batch_key()), setting each job's `begun`; each is finished by its backend's
  /// finish_correction(). The default begins them one by one; the Vulkan backend records them
  /// into one submission. Throws what begin_correction() throws.
  virtual void begin_correction_all(std::span<CorrectionJob> jobs);

  /// Which batch this backend's jobs may join: the jobs of backends that give the same non-null
  /// key are computed together by one compute_all() of any of them (compute_compliance()). The
  /// Vulkan backend's key is its device context (the jobs of every object on one device go into
  /// one submission); a decorator has a key of its own and forwards to what it wraps. Null (the
  /// default): this backend's jobs are computed one by one.
  virtual const void* batch_key() const { return nullptr; }
  /// Computes every job of `jobs`, each with its own backend's factor; every job's backend has this
  /// backend's batch_key(). The same W and W_O, to the bit, as compute() per job, which is what
  /// the default does, job after job. Throws what compute() throws; after a throw the outputs of
  /// the jobs are unspecified.
  virtual void compute_all(std::span<ComplianceJob> jobs);
  /// compute_all() in two halves, so that the caller's other jobs run while a device computes
  /// (compute_compliance() does so): begin_compute_all() prepares, records and submits every job
  /// and returns true, or returns false having done nothing (the default: the caller then calls
  /// compute_all()); finish_compute_all(), with the same jobs after a begin that returned true,
  /// waits for them and writes their W and W_O. The same bits as compute_all(); throws what it throws.
  virtual bool begin_compute_all(std::span<ComplianceJob> /*jobs*/) { return false; }
  virtual void finish_compute_all(std::span<ComplianceJob> /*jobs*/) {}
};

/// The corrections of several objects begun in one call per batch, grouped as compute_compliance()
/// groups (reordering the span, stably, without allocating).
void begin_corrections(std::span<CorrectionJob> jobs);

/// The compliance of several objects in one call (the batches that compute asynchronously are
/// begun first, the other jobs computed meanwhile, then the begun ones finished): groups `jobs` by their backends' batch_key()
/// (reordering the span, stably, without allocating) and hands each group to one compute_all();
/// a job whose backend has no key is computed alone by compute(). W and W_O of every job are
/// those of compute() on its backend, to the bit.
void compute_compliance(std::span<ComplianceJob> jobs);

}  // namespace isoneedle
