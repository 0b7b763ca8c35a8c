// The BLAS probe (blas.hpp): which implementation serves dgemm_ in this process, and OpenBLAS's
// thread count, through the dynamic linker (dlsym, dladdr, dl_iterate_phdr).
#include "isoneedle/host/blas.hpp"

#include <dlfcn.h>
#include <link.h>

#include <algorithm>
#include <cctype>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <system_error>
#include <vector>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"

namespace isoneedle::host {
namespace {

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char ch) { return static_cast<char>(std::tolower(ch)); });
  return s;
}

std::string resolved(const char* path) {
  if (!path || !*path) return {};
  std::error_code ec;
  const auto canonical = std::filesystem::canonical(path, ec);
  return ec ? std::string(path) : canonical.string();
}

/// Vendor from a (resolved) library path; empty if the path names no BLAS.
std::string vendor_from_path(const std::string& path) {
  const std::string p = lower(path);
  if (p.find("openblas") != std::string::npos) return "OpenBLAS";
  if (p.find("mkl") != std::string::npos) return "Intel MKL";
  if (p.find("blis") != std::string::npos) return "BLIS";
  if (p.find("atlas") != std::string::npos) return "ATLAS";
  if (p.find("libblas") != std::string::npos || p.find("refblas") != std::string::npos) return "reference BLAS";
  return {};
}

int collect_blas(struct dl_phdr_info* info, size_t, void* data) {
  auto* found = static_cast<std::vector<std::string>*>(data);
  const std::string v = vendor_from_path(resolved(info->dlpi_name));
  if (!v.empty()) found->push_back(v);
  return 0;
}

}  // namespace

std::string blas_vendor() {
  // The implementation that actually serves dgemm_ (CHOLMOD's supernodal kernel) wins: several
  // BLAS libraries can be mapped at once (e.g. libblas.so.3 and libopenblas.so.0).
  if (void* sym = dlsym(RTLD_DEFAULT, "dgemm_")) {
    Dl_info info{};
    if (dladdr(sym, &info) && info.dli_fname) {
      const std::string v = vendor_from_path(resolved(info.dli_fname));
      // Debian's alternatives name OpenBLAS's libblas.so.3 ".../openblas-pthread/libblas.so.3".
      if (!v.empty()) {
        if (v == "reference BLAS") {
          void* handle = dlopen(info.dli_fname, RTLD_LAZY | RTLD_NOLOAD);
          const bool openblas = handle && dlsym(handle, "openblas_get_config");
          if (handle) dlclose(handle);
          if (openblas) return "OpenBLAS";
        }
        return v;
      }
    }
  }
  if (dlsym(RTLD_DEFAULT, "openblas_get_config")) return "OpenBLAS";
  if (dlsym(RTLD_DEFAULT, "mkl_get_version")) return "Intel MKL";
  std::vector<std::string> found;
  dl_iterate_phdr(collect_blas, &found);
  for (const char* preferred : {"OpenBLAS", "Intel MKL", "BLIS", "ATLAS", "reference BLAS"})
    if (std::find(found.begin(), found.end(), preferred) != found.end()) return preferred;
  return "unknown";
}

namespace {
/// An OpenBLAS entry point by name: in the global scope, else in the library serving dgemm_
/// (Debian's alternatives load OpenBLAS as libblas.so.3).
void* openblas_symbol(const char* name) {
  if (void* sym = dlsym(RTLD_DEFAULT, name)) return sym;
  void* dgemm = dlsym(RTLD_DEFAULT, "dgemm_");
  Dl_info info{};
  if (!dgemm || !dladdr(dgemm, &info) || !info.dli_fname) return nullptr;
  void* handle = dlopen(info.dli_fname, RTLD_LAZY | RTLD_NOLOAD);
  if (!handle) return nullptr;
  void* sym = dlsym(handle, name);
  dlclose(handle);  // NOLOAD: the library stays mapped, the symbol valid
  return sym;
}
}  // namespace

int blas_threads() {
  using Get = int (*)();
  const auto get = reinterpret_cast<Get>(openblas_symbol("openblas_get_num_threads"));
  return get ? get() : -1;
}

int set_blas_threads(int threads) {
  ISONEEDLE_ASSERT(threads >= 1, "set_blas_threads: at least one thread");
  using Set = void (*)(int);
  const auto set = reinterpret_cast<Set>(openblas_symbol("openblas_set_num_threads"));
  if (!set) return -1;
  const int previous = blas_threads();
  set(threads);
  return previous;
}

void reserve_blas_buffer() {
  thread_local bool reserved = false;
  if (reserved) return;
  using Potrf = void (*)(const char*, const int*, double*, const int*, int*);
  static const auto potrf = reinterpret_cast<Potrf>(openblas_symbol("openblas_get_config") ? dlsym(RTLD_DEFAULT, "dpotrf_") : nullptr);
  if (potrf != nullptr) {
    // OpenBLAS's BUFFER_SIZE (32 << 22 bytes on x86_64) and the page it adds for alignment.
    constexpr std::size_t k_buffer = (std::size_t{32} << 22) + (std::size_t{1} << 16);
    void* room = std::malloc(k_buffer);
    if (room == nullptr)
      throw Error("out of memory: OpenBLAS needs " + std::to_string(k_buffer >> 20) +
                  " MiB of address space for this thread's buffer and the process cannot get it (a `ulimit -v` "
                  "limit?); raise the limit, or use \"factorization\": \"simplicial\" (no BLAS)");
    std::free(room);
    double one = 1.0;
    const int n = 1;
    int info = 0;
    potrf("L", &n, &one, &n, &info);  // OpenBLAS takes this thread's buffer here, while there is room
  }
  reserved = true;
}

bool blas_is_optimized() {
  const std::string v = blas_vendor();
  return v == "OpenBLAS" || v == "Intel MKL" || v == "BLIS" || v == "ATLAS";
}

}  // namespace isoneedle::host
