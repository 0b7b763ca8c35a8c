// CHOLMOD wrapper: see cholmod_factorization.hpp and docs/factorization.md. The BLAS probe is in
// blas_probe.cpp.
#include "isoneedle/host/cholmod_factorization.hpp"

#include <atomic>
#include <cstdint>

#include <cholmod.h>

#include <algorithm>
#include <string>
#include <utility>
#include <vector>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/host/suitesparse_memory_pool.hpp"
#include "cholmod_openmp.hpp"

namespace isoneedle::host {
namespace {

const char* status_name(int status) {
  switch (status) {
    case CHOLMOD_OK: return "CHOLMOD_OK";
    case CHOLMOD_NOT_INSTALLED: return "CHOLMOD_NOT_INSTALLED (method not compiled into this CHOLMOD)";
    case CHOLMOD_OUT_OF_MEMORY: return "CHOLMOD_OUT_OF_MEMORY";
    case CHOLMOD_TOO_LARGE: return "CHOLMOD_TOO_LARGE (integer overflow)";
    case CHOLMOD_INVALID: return "CHOLMOD_INVALID (invalid input)";
    case CHOLMOD_GPU_PROBLEM: return "CHOLMOD_GPU_PROBLEM";
    case CHOLMOD_NOT_POSDEF: return "CHOLMOD_NOT_POSDEF";
    case CHOLMOD_DSMALL: return "CHOLMOD_DSMALL (tiny pivot)";
    default: return "unknown CHOLMOD status";
  }
}

[[noreturn]] void throw_cholmod(const char* call, const cholmod_common& c) {
  throw NumericalError(std::string("CHOLMOD ") + call + " failed: " + status_name(c.status) + " (status " +
                       std::to_string(c.status) + ")");
}

/// A cholmod_sparse header over an Eigen CSC matrix: no copy. CHOLMOD only reads A in
/// analyze/factorize/spsolve, hence the const_casts. `A` must be compressed.
cholmod_sparse view_of(const SparseMatrix& A, int stype) {
  cholmod_sparse s{};
  s.nrow = static_cast<size_t>(A.rows());
  s.ncol = static_cast<size_t>(A.cols());
  s.nzmax = static_cast<size_t>(A.nonZeros());
  s.p = const_cast<int*>(A.outerIndexPtr());
  s.i = const_cast<int*>(A.innerIndexPtr());
  s.nz = nullptr;
  s.x = const_cast<double*>(A.valuePtr());
  s.z = nullptr;
  s.stype = stype;
  s.itype = CHOLMOD_INT;
  s.xtype = CHOLMOD_REAL;
  s.dtype = CHOLMOD_DOUBLE;
  s.sorted = 1;  // Eigen keeps inner indices sorted in compressed mode
  s.packed = 1;
  return s;
}

/// A cholmod_dense header over contiguous column-major memory.
cholmod_dense view_of_dense(const double* data, Index rows, Index cols) {
  cholmod_dense d{};
  d.nrow = static_cast<size_t>(rows);
  d.ncol = static_cast<size_t>(cols);
  d.nzmax = static_cast<size_t>(rows * cols);
  d.d = static_cast<size_t>(rows);
  d.x = const_cast<double*>(data);
  d.z = nullptr;
  d.xtype = CHOLMOD_REAL;
  d.dtype = CHOLMOD_DOUBLE;
  return d;
}

int to_cholmod_sys(FactorSystem s) {
  switch (s) {
    case FactorSystem::A: return CHOLMOD_A;
    case FactorSystem::LDLt: return CHOLMOD_LDLt;
    case FactorSystem::LD: return CHOLMOD_LD;
    case FactorSystem::DLt: return CHOLMOD_DLt;
    case FactorSystem::L: return CHOLMOD_L;
    case FactorSystem::Lt: return CHOLMOD_Lt;
    case FactorSystem::D: return CHOLMOD_D;
    case FactorSystem::P: return CHOLMOD_P;
    case FactorSystem::Pt: return CHOLMOD_Pt;
  }
  return CHOLMOD_A;
}

/// Frees a temporary CHOLMOD factor on scope exit.
struct FactorGuard {
  cholmod_factor* f;
  cholmod_common* c;
  ~FactorGuard() {
    if (f) cholmod_free_factor(&f, c);
  }
};
struct SparseGuard {
  cholmod_sparse* s;
  cholmod_common* c;
  ~SparseGuard() {
    if (s) cholmod_free_sparse(&s, c);
  }
};

}  // namespace

/// Numbers for SparseFactor::pattern_epoch / values_epoch, unique in the process.
std::uint64_t next_epoch() {
  static std::atomic<std::uint64_t> counter{0};
  return counter.fetch_add(1, std::memory_order_relaxed) + 1;
}

struct CholmodFactorization::Impl {
  cholmod_common common{};
  std::uint64_t pattern_epoch = 0;  ///< of the last analysis
  std::uint64_t values_epoch = 0;   ///< of the last numeric factorization
  cholmod_factor* factor = nullptr;
  bool factorized = false;
  int analyses = 0;
  int inlined_regions = 0;
  int n = 0;
  std::vector<int> pattern_outer;  ///< analysed pattern, to detect changes in factorize()
  std::vector<int> pattern_inner;
  // Reusable workspace for cholmod_solve2 (no allocation per dense solve of the same width).
  cholmod_dense* X = nullptr;
  cholmod_dense* Y = nullptr;
  cholmod_dense* E = nullptr;

  explicit Impl(const CholmodOptions& o) {
    // Before CHOLMOD allocates anything: its per-call temporaries come from the pool's cache once
    // warm (no heap allocation per step, docs/factorization.md "Allocation-free steps").
    install_suitesparse_memory_pool();
    cholmod_start(&common);
    common.print = 0;  // we report errors ourselves, as typed exceptions
    common.error_handler = nullptr;
    common.itype = CHOLMOD_INT;
    common.final_ll = 0;  // simplicial factors stay LDLᵀ; supernodal ones are always LLᵀ
    switch (o.kind) {
      case FactorKind::automatic: common.supernodal = CHOLMOD_AUTO; break;
      case FactorKind::simplicial_ldlt: common.supernodal = CHOLMOD_SIMPLICIAL; break;
      case FactorKind::supernodal_llt: common.supernodal = CHOLMOD_SUPERNODAL; break;
    }
    switch (o.ordering) {
      case FillOrdering::automatic: break;  // CHOLMOD's defaults
      case FillOrdering::amd:
        common.nmethods = 1;
        common.method[0].ordering = CHOLMOD_AMD;
        common.postorder = 1;
        break;
      case FillOrdering::metis:
        common.nmethods = 1;
        common.method[0].ordering = CHOLMOD_METIS;
        common.postorder = 1;
        break;
      case FillOrdering::natural:
        common.nmethods = 1;
        common.method[0].ordering = CHOLMOD_NATURAL;
        common.postorder = 0;  // keep P = I so columns keep their names
        break;
    }
  }
  ~Impl() {
    if (X) cholmod_free_dense(&X, &common);
    if (Y) cholmod_free_dense(&Y, &common);
    if (E) cholmod_free_dense(&E, &common);
    if (factor) cholmod_free_factor(&factor, &common);
    cholmod_finish(&common);
  }
  Impl(const Impl&) = delete;
  Impl& operator=(const Impl&) = delete;

  bool same_pattern(const SparseMatrix& A) const {
    if (!factor || A.rows() != n || A.cols() != n) return false;
    if (static_cast<size_t>(A.nonZeros()) != pattern_inner.size()) return false;
    return std::equal(pattern_outer.begin(), pattern_outer.end(), A.outerIndexPtr()) &&
           std::equal(pattern_inner.begin(), pattern_inner.end(), A.innerIndexPtr());
  }
};

CholmodFactorization::CholmodFactorization(CholmodOptions options)
    : m_impl(std::make_unique<Impl>(options)), m_options(options) {}
CholmodFactorization::~CholmodFactorization() = default;
CholmodFactorization::CholmodFactorization(CholmodFactorization&& other) noexcept = default;
CholmodFactorization& CholmodFactorization::operator=(CholmodFactorization&& other) noexcept = default;

void CholmodFactorization::analyze(const SparseMatrix& A) {
  ISONEEDLE_ASSERT(m_impl, "CholmodFactorization used after move");
  ISONEEDLE_ASSERT(A.rows() == A.cols(), "analyze: A must be square");
  if (!A.isCompressed()) {
    SparseMatrix compressed = A;
    compressed.makeCompressed();
    analyze(compressed);
    return;
  }
  Impl& s = *m_impl;
  s.factorized = false;
  if (s.factor) cholmod_free_factor(&s.factor, &s.common);
  const int stype = m_options.triangle == StoredTriangle::lower ? -1 : 1;
  cholmod_sparse a = view_of(A, stype);
  s.factor = cholmod_analyze(&a, &s.common);
  if (!s.factor || s.common.status < CHOLMOD_OK) {
    if (s.factor) cholmod_free_factor(&s.factor, &s.common);
    s.n = 0;
    throw_cholmod("cholmod_analyze", s.common);
  }
  s.n = static_cast<int>(A.rows());
  s.pattern_outer.assign(A.outerIndexPtr(), A.outerIndexPtr() + A.cols() + 1);
  s.pattern_inner.assign(A.innerIndexPtr(), A.innerIndexPtr() + A.nonZeros());
  s.pattern_epoch = next_epoch();
  ++s.analyses;
}

CholmodFactorization CholmodFactorization::copy_analysis() const {
  ISONEEDLE_ASSERT(m_impl && m_impl->factor, "copy_analysis: analyze() first");
  const Impl& s = *m_impl;
  CholmodFactorization copy(m_options);
  Impl& c = *copy.m_impl;
  // The symbolic part only: a numeric factor is reduced to its pattern on the copy.
  c.factor = cholmod_copy_factor(s.factor, &c.common);
  if (!c.factor) throw_cholmod("cholmod_copy_factor", c.common);
  if (c.factor->xtype != CHOLMOD_PATTERN &&
      !cholmod_change_factor(CHOLMOD_PATTERN, c.factor->is_ll, c.factor->is_super, 0, 0, c.factor, &c.common))
    throw_cholmod("cholmod_change_factor", c.common);
  c.n = s.n;
  c.pattern_outer = s.pattern_outer;
  c.pattern_inner = s.pattern_inner;
  c.pattern_epoch = s.pattern_epoch;
  return copy;
}

FactorStatus CholmodFactorization::try_factorize(const SparseMatrix& A) {
  ISONEEDLE_ASSERT(m_impl, "CholmodFactorization used after move");
  ISONEEDLE_ASSERT(A.rows() == A.cols(), "factorize: A must be square");
  if (!A.isCompressed()) {
    SparseMatrix compressed = A;
    compressed.makeCompressed();
    return try_factorize(compressed);
  }
  Impl& s = *m_impl;
  if (!s.same_pattern(A)) analyze(A);
  s.factorized = false;
  const int stype = m_options.triangle == StoredTriangle::lower ? -1 : 1;
  cholmod_sparse a = view_of(A, stype);
  if (s.factor->is_super) reserve_blas_buffer();  // an Error instead of OpenBLAS's endless retry
  int ok = 0;
  if (m_options.openmp) {
    ok = cholmod_factorize(&a, s.factor, &s.common);
    s.inlined_regions = 0;
  } else {
    const detail::InlineOpenMPScope inline_openmp;
    ok = cholmod_factorize(&a, s.factor, &s.common);
    s.inlined_regions = inline_openmp.inlined_regions();
  }
  if (!ok || s.common.status < CHOLMOD_OK) throw_cholmod("cholmod_factorize", s.common);

  FactorStatus status;
  const auto* perm = static_cast<const int*>(s.factor->Perm);
  int failed = -1;
  if (s.common.status == CHOLMOD_NOT_POSDEF || s.factor->minor < static_cast<size_t>(s.n)) {
    failed = static_cast<int>(s.factor->minor);
  } else if (!s.factor->is_ll && !s.factor->is_super) {
    // LDLᵀ: CHOLMOD accepts negative pivots d_k (LDLᵀ exists for many indefinite matrices), but
    // A must be SPD here, so a pivot d_k ≤ 0 (or NaN) is a failure like in LLᵀ.
    const auto* Lp = static_cast<const int*>(s.factor->p);
    const auto* Lx = static_cast<const double*>(s.factor->x);
    for (int k = 0; k < s.n; ++k) {
      if (!(Lx[Lp[k]] > 0.0)) {
        failed = k;
        break;
      }
    }
  }
  if (failed >= 0) {
    status.ok = false;
    status.failed_column = failed;
    status.failed_column_of_A = perm ? perm[failed] : failed;
    return status;
  }
  s.factorized = true;
  s.values_epoch = next_epoch();
  status.ok = true;
  return status;
}

void CholmodFactorization::factorize(const SparseMatrix& A) {
  const FactorStatus st = try_factorize(A);
  if (!st.ok) {
    throw NumericalError("CHOLMOD factorization: matrix is not positive definite: non-positive pivot at column " +
                         std::to_string(st.failed_column_of_A) + " of A (column " +
                         std::to_string(st.failed_column) + " of the permuted matrix P A P^T, n = " +
                         std::to_string(m_impl->n) + ")");
  }
}

void CholmodFactorization::solve(const Eigen::Ref<const VectorX>& b, Eigen::Ref<VectorX> x) const {
  ISONEEDLE_ASSERT(m_impl && m_impl->factorized, "solve: factorize() first");
  Impl& s = *m_impl;
  ISONEEDLE_ASSERT(b.size() == s.n && x.size() == s.n, "solve: b and x must have length n");
  if (s.n == 0) return;
  cholmod_dense B = view_of_dense(b.data(), s.n, 1);
  if (!cholmod_solve2(CHOLMOD_A, s.factor, &B, nullptr, &s.X, nullptr, &s.Y, &s.E, &s.common))
    throw_cholmod("cholmod_solve2", s.common);
  x = Eigen::Map<const VectorX>(static_cast<const double*>(s.X->x), s.n);
}

MatrixX CholmodFactorization::solve(const MatrixX& B) const { return solve(B, FactorSystem::A); }

MatrixX CholmodFactorization::solve(const MatrixX& B, FactorSystem system) const {
  ISONEEDLE_ASSERT(m_impl && m_impl->factorized, "solve: factorize() first");
  Impl& s = *m_impl;
  ISONEEDLE_ASSERT(B.rows() == s.n, "solve: B must have n rows");
  if (B.cols() == 0 || s.n == 0) return MatrixX(B.rows(), B.cols());
  cholmod_dense Bd = view_of_dense(B.data(), B.rows(), B.cols());
  if (!cholmod_solve2(to_cholmod_sys(system), s.factor, &Bd, nullptr, &s.X, nullptr, &s.Y, &s.E, &s.common))
    throw_cholmod("cholmod_solve2", s.common);
  return Eigen::Map<const MatrixX, 0, Eigen::OuterStride<>>(static_cast<const double*>(s.X->x), B.rows(),
                                                             B.cols(), Eigen::OuterStride<>(s.X->d));
}

SparseMatrix CholmodFactorization::solve(const SparseMatrix& B, FactorSystem system) const {
  ISONEEDLE_ASSERT(m_impl && m_impl->factorized, "solve: factorize() first");
  Impl& s = *m_impl;
  ISONEEDLE_ASSERT(B.rows() == s.n, "solve: B must have n rows");
  if (!B.isCompressed()) {
    SparseMatrix compressed = B;
    compressed.makeCompressed();
    return solve(compressed, system);
  }
  if (B.cols() == 0 || s.n == 0) return SparseMatrix(B.rows(), B.cols());
  cholmod_sparse b = view_of(B, 0);
  SparseGuard X{cholmod_spsolve(to_cholmod_sys(system), s.factor, &b, &s.common), &s.common};
  if (!X.s) throw_cholmod("cholmod_spsolve", s.common);
  if (!X.s->sorted) cholmod_sort(X.s, &s.common);
  ISONEEDLE_ASSERT(X.s->packed, "cholmod_spsolve returned an unpacked matrix");
  const auto* p = static_cast<const int*>(X.s->p);
  const Eigen::Map<const SparseMatrix> map(static_cast<Index>(X.s->nrow), static_cast<Index>(X.s->ncol),
                                           p[X.s->ncol], p, static_cast<const int*>(X.s->i),
                                           static_cast<const double*>(X.s->x));
  return SparseMatrix(map);
}

namespace {
/// Columns of a supernodal LLᵀ factor read straight from its supernodes into `f`, without
/// CHOLMOD's conversion (which allocates and copies the whole factor twice): column j = k1 + c of
/// supernode s holds rows Ls[psi + c ..) and values Lx[psx + c·nsrow + c ..). Relaxed supernodes
/// carry explicit zeros; they are kept, so the pattern is the same every step. Storage of `f` is
/// reused when the pattern is unchanged (no allocation per step).
void supernodal_view(const cholmod_factor& L, SparseFactor& f) {
  const int n = static_cast<int>(L.n);
  const auto* super = static_cast<const int*>(L.super);
  const auto* pi = static_cast<const int*>(L.pi);
  const auto* px = static_cast<const int*>(L.px);
  const auto* Ls = static_cast<const int*>(L.s);
  const auto* Lx = static_cast<const double*>(L.x);
  const auto* perm = static_cast<const int*>(L.Perm);
  f.n = n;
  f.perm.assign(perm, perm + n);
  f.diagonal.clear();
  f.col_ptr.resize(static_cast<size_t>(n) + 1);
  f.col_ptr[0] = 0;
  const int nsuper = static_cast<int>(L.nsuper);
  for (int sn = 0; sn < nsuper; ++sn) {
    const int nsrow = pi[sn + 1] - pi[sn];
    for (int j = super[sn]; j < super[sn + 1]; ++j) f.col_ptr[static_cast<size_t>(j) + 1] = f.col_ptr[j] + nsrow - (j - super[sn]);
  }
  const auto nnz = static_cast<size_t>(f.col_ptr[n]);
  f.row_index.resize(nnz);
  f.values.resize(nnz);
  f.parent.resize(static_cast<size_t>(n));
  for (int sn = 0; sn < nsuper; ++sn) {
    const int nsrow = pi[sn + 1] - pi[sn];
    for (int j = super[sn]; j < super[sn + 1]; ++j) {
      const int c = j - super[sn];
      const int count = nsrow - c;
      const int dst = f.col_ptr[j];
      std::copy(Ls + pi[sn] + c, Ls + pi[sn] + nsrow, f.row_index.begin() + dst);
      std::copy(Lx + px[sn] + static_cast<std::ptrdiff_t>(c) * nsrow + c, Lx + px[sn] + static_cast<std::ptrdiff_t>(c) * nsrow + nsrow,
                f.values.begin() + dst);
      f.parent[static_cast<size_t>(j)] = count > 1 ? f.row_index[static_cast<size_t>(dst) + 1] : -1;
    }
  }
}
}  // namespace

SparseFactor CholmodFactorization::factor_view() const {
  SparseFactor f;
  factor_view(f);
  return f;
}

void CholmodFactorization::factor_view(SparseFactor& f) const {
  ISONEEDLE_ASSERT(m_impl && m_impl->factorized, "factor_view: factorize() first");
  Impl& s = *m_impl;
  f.pattern_epoch = s.pattern_epoch;
  f.values_epoch = s.values_epoch;
  if (s.factor->is_super) {
    supernodal_view(*s.factor, f);
    return;
  }
  // Column j is read as Lnz[j] entries from Lp[j], which is right for a packed or unpacked factor,
  // so a monotonic simplicial factor (what cholmod_factorize leaves after cholmod_analyze) is read
  // in place: no copy and no allocation per step (real-time hygiene, tests/host/test_realtime.cpp).
  // Otherwise: a simplicial, packed, monotonic copy of the same LLᵀ/LDLᵀ kind.
  FactorGuard copy{nullptr, &s.common};
  const cholmod_factor* source = s.factor;
  if (!s.factor->is_monotonic) {
    copy.f = cholmod_copy_factor(s.factor, &s.common);
    if (!copy.f) throw_cholmod("cholmod_copy_factor", s.common);
    if (!cholmod_change_factor(CHOLMOD_REAL, copy.f->is_ll, 0, 1, 1, copy.f, &s.common))
      throw_cholmod("cholmod_change_factor", s.common);
    source = copy.f;
  }
  const cholmod_factor& L = *source;
  const int n = static_cast<int>(L.n);
  const auto* Lp = static_cast<const int*>(L.p);
  const auto* Li = static_cast<const int*>(L.i);
  const auto* Lnz = static_cast<const int*>(L.nz);
  const auto* Lx = static_cast<const double*>(L.x);
  const auto* perm = static_cast<const int*>(L.Perm);

  f.n = n;
  f.perm.assign(perm, perm + n);
  f.col_ptr.assign(static_cast<size_t>(n) + 1, 0);
  for (int j = 0; j < n; ++j) f.col_ptr[j + 1] = f.col_ptr[j] + Lnz[j];
  const auto nnz = static_cast<size_t>(f.col_ptr[n]);
  f.row_index.resize(nnz);
  f.values.resize(nnz);
  f.parent.assign(static_cast<size_t>(n), -1);
  const bool ldlt = !L.is_ll;
  if (ldlt) f.diagonal.resize(static_cast<size_t>(n)); else f.diagonal.clear();
  std::vector<std::pair<int, double>> column;
  for (int j = 0; j < n; ++j) {
    const int src = Lp[j];
    const int cnt = Lnz[j];
    const int dst = f.col_ptr[j];
    ISONEEDLE_ASSERT(cnt >= 1 && Li[src] == j, "CHOLMOD factor column without its diagonal first");
    bool sorted = true;
    for (int q = 1; q < cnt; ++q) sorted = sorted && Li[src + q] > Li[src + q - 1];
    if (sorted) {
      std::copy(Li + src, Li + src + cnt, f.row_index.begin() + dst);
      std::copy(Lx + src, Lx + src + cnt, f.values.begin() + dst);
    } else {
      column.clear();
      for (int q = 0; q < cnt; ++q) column.emplace_back(Li[src + q], Lx[src + q]);
      std::sort(column.begin(), column.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
      for (int q = 0; q < cnt; ++q) {
        f.row_index[dst + q] = column[q].first;
        f.values[dst + q] = column[q].second;
      }
    }
    if (ldlt) {
      // CHOLMOD keeps D on the diagonal of a simplicial LDLᵀ factor; SparseFactor stores the
      // unit diagonal explicitly and D apart.
      f.diagonal[j] = f.values[dst];
      f.values[dst] = 1.0;
    }
    // Elimination tree of P A Pᵀ from the pattern of L: parent(j) = min{i > j : L(i,j) ≠ 0}.
    if (cnt > 1) f.parent[j] = f.row_index[dst + 1];
  }
}

int CholmodFactorization::rows() const { return m_impl ? m_impl->n : 0; }

std::uint64_t CholmodFactorization::values_epoch() const {
  ISONEEDLE_ASSERT(m_impl && m_impl->factorized, "values_epoch: factorize() first");
  return m_impl->values_epoch;
}

Index CholmodFactorization::factor_nonzeros() const {
  ISONEEDLE_ASSERT(m_impl && m_impl->factor, "factor_nonzeros: analyze() first");
  const cholmod_factor& L = *m_impl->factor;
  Index total = 0;
  if (L.is_super) {
    const auto* super = static_cast<const int*>(L.super);
    const auto* pi = static_cast<const int*>(L.pi);
    for (size_t k = 0; k < L.nsuper; ++k) {
      const Index ncol = super[k + 1] - super[k];
      const Index nrow = pi[k + 1] - pi[k];
      total += ncol * nrow - ncol * (ncol - 1) / 2;  // lower trapezoid of the nrow × ncol block
    }
  } else if (m_impl->factorized && L.nz) {
    const auto* nz = static_cast<const int*>(L.nz);
    for (size_t j = 0; j < L.n; ++j) total += nz[j];
  } else {
    const auto* cc = static_cast<const int*>(L.ColCount);
    for (size_t j = 0; j < L.n; ++j) total += cc[j];
  }
  return total;
}

bool CholmodFactorization::is_supernodal() const {
  ISONEEDLE_ASSERT(m_impl && m_impl->factor, "is_supernodal: analyze() first");
  return m_impl->factor->is_super != 0;
}

bool CholmodFactorization::is_llt() const {
  ISONEEDLE_ASSERT(m_impl && m_impl->factorized, "is_llt: factorize() first");
  return m_impl->factor->is_ll != 0;
}

bool CholmodFactorization::is_analyzed() const { return m_impl && m_impl->factor; }
bool CholmodFactorization::is_factorized() const { return m_impl && m_impl->factorized; }
int CholmodFactorization::inlined_parallel_regions() const { return m_impl ? m_impl->inlined_regions : 0; }
int CholmodFactorization::analysis_count() const { return m_impl ? m_impl->analyses : 0; }

FillOrdering CholmodFactorization::ordering_used() const {
  ISONEEDLE_ASSERT(m_impl && m_impl->factor, "ordering_used: analyze() first");
  switch (m_impl->factor->ordering) {
    case CHOLMOD_AMD: return FillOrdering::amd;
    case CHOLMOD_METIS:
    case CHOLMOD_NESDIS: return FillOrdering::metis;
    case CHOLMOD_NATURAL:
    case CHOLMOD_POSTORDERED: return FillOrdering::natural;
    default: return FillOrdering::automatic;
  }
}

const char* to_string(FillOrdering ordering) {
  switch (ordering) {
    case FillOrdering::automatic: return "automatic";
    case FillOrdering::amd: return "amd";
    case FillOrdering::metis: return "metis";
    case FillOrdering::natural: return "natural";
  }
  return "?";
}

const char* to_string(FactorKind kind) {
  switch (kind) {
    case FactorKind::automatic: return "automatic";
    case FactorKind::simplicial_ldlt: return "simplicial_ldlt";
    case FactorKind::supernodal_llt: return "supernodal_llt";
  }
  return "?";
}

}  // namespace isoneedle::host
