// Size-class cache behind SuiteSparse's allocator hooks: see suitesparse_memory_pool.hpp and
// docs/factorization.md ("Allocation-free steps").
#include "isoneedle/host/suitesparse_memory_pool.hpp"

#include <SuiteSparse_config.h>

#include <array>
#include <bit>
#include <cstdint>
#include <cstring>
#include <mutex>
#include <new>

namespace isoneedle::host {
namespace {

/// Header in front of every pool block: 16 bytes, so the payload keeps malloc's 16-byte alignment.
/// Both words carry a tag, so a block that did not come from the pool (allocated before the
/// installation) is told apart: glibc's chunk header before a foreign pointer never holds
/// k_tag_high in the upper half of its size word (that would be a chunk of > 10^18 bytes).
struct Header {
  std::uint64_t magic;
  std::uint64_t tagged_class;  ///< (k_tag_high << 32) | size class
};
static_assert(sizeof(Header) == 16);

constexpr std::uint64_t k_magic = 0x69736f6e65656431ULL;  // "isoneed1"
constexpr std::uint64_t k_tag_high = 0x5350504fULL;        // "SPPO"
constexpr unsigned k_min_class = 5;                        // 32-byte payloads at least
constexpr unsigned k_max_class = 30;                       // 1 GiB; above: not cached
constexpr unsigned k_direct = 63;                          // class of an uncached (huge) block

struct Pool {
  std::mutex mutex;
  std::array<void*, k_max_class + 1> free_list{};  ///< intrusive lists through the payloads
  void* (*up_malloc)(std::size_t) = nullptr;
  void* (*up_realloc)(void*, std::size_t) = nullptr;
  void (*up_free)(void*) = nullptr;
  SuiteSparsePoolStatistics stats;
};

// Never destroyed: CHOLMOD objects freed during static destruction still find the pool.
alignas(Pool) unsigned char g_storage[sizeof(Pool)];
Pool* g_pool = nullptr;
std::once_flag g_once;

unsigned class_of(std::size_t n) {
  if (n <= (std::size_t{1} << k_min_class)) return k_min_class;
  const auto c = static_cast<unsigned>(std::bit_width(n - 1));
  return c <= k_max_class ? c : k_direct;
}

std::size_t capacity_of(unsigned c) { return std::size_t{1} << c; }

Header* header_of(void* p) { return static_cast<Header*>(p) - 1; }

/// The class of a pool block, or −1 for a foreign one.
int pool_class(void* p) {
  const Header* h = header_of(p);
  if (h->magic != k_magic || (h->tagged_class >> 32) != k_tag_high) return -1;
  return static_cast<int>(h->tagged_class & 0xffffffffULL);
}

void* pool_malloc(std::size_t n) {
  Pool& pool = *g_pool;
  const unsigned c = class_of(n);
  void* payload = nullptr;
  {
    const std::lock_guard<std::mutex> lock(pool.mutex);
    ++pool.stats.requests;
    if (c != k_direct && pool.free_list[c]) {
      payload = pool.free_list[c];
      std::memcpy(&pool.free_list[c], payload, sizeof(void*));  // next pointer kept in the payload
      ++pool.stats.hits;
      --pool.stats.cached_blocks;
      pool.stats.cached_bytes -= capacity_of(c);
      ++pool.stats.live_blocks;
    }
  }
  if (payload) return payload;
  if (c == k_direct && n > SIZE_MAX - sizeof(Header)) return nullptr;
  void* raw = pool.up_malloc(sizeof(Header) + (c == k_direct ? n : capacity_of(c)));
  if (!raw) return nullptr;
  auto* h = static_cast<Header*>(raw);
  h->magic = k_magic;
  h->tagged_class = (k_tag_high << 32) | c;
  {
    const std::lock_guard<std::mutex> lock(pool.mutex);
    ++pool.stats.misses;
    ++pool.stats.live_blocks;
  }
  return h + 1;
}

void pool_free(void* p) {
  if (!p) return;
  Pool& pool = *g_pool;
  const int c = pool_class(p);
  if (c < 0) {  // allocated before the pool was installed
    pool.up_free(p);
    return;
  }
  if (static_cast<unsigned>(c) == k_direct) {
    {
      const std::lock_guard<std::mutex> lock(pool.mutex);
      --pool.stats.live_blocks;
    }
    header_of(p)->magic = 0;
    pool.up_free(header_of(p));
    return;
  }
  const std::lock_guard<std::mutex> lock(pool.mutex);
  std::memcpy(p, &pool.free_list[static_cast<unsigned>(c)], sizeof(void*));
  pool.free_list[static_cast<unsigned>(c)] = p;
  --pool.stats.live_blocks;
  ++pool.stats.cached_blocks;
  pool.stats.cached_bytes += capacity_of(static_cast<unsigned>(c));
}

void* pool_calloc(std::size_t count, std::size_t size) {
  if (size != 0 && count > SIZE_MAX / size) return nullptr;
  const std::size_t n = count * size;
  void* p = pool_malloc(n);
  if (p) std::memset(p, 0, n);  // a cached block holds old data
  return p;
}

void* pool_realloc(void* p, std::size_t n) {
  if (!p) return pool_malloc(n);
  const int c = pool_class(p);
  if (c < 0) return g_pool->up_realloc(p, n);  // a foreign block stays foreign
  if (static_cast<unsigned>(c) == k_direct) {  // uncached: grown or shrunk in place by upstream
    if (n > SIZE_MAX - sizeof(Header)) return nullptr;
    void* raw = g_pool->up_realloc(header_of(p), sizeof(Header) + n);  // the header moves with it
    return raw ? static_cast<Header*>(raw) + 1 : nullptr;
  }
  const std::size_t capacity = capacity_of(static_cast<unsigned>(c));
  if (n <= capacity) return p;  // fits its class: no copy
  void* q = pool_malloc(n);
  if (!q) return nullptr;  // SuiteSparse_realloc keeps the old block on failure
  std::memcpy(q, p, capacity);
  pool_free(p);
  return q;
}

}  // namespace

void install_suitesparse_memory_pool() {
  std::call_once(g_once, [] {
    Pool* pool = ::new (static_cast<void*>(g_storage)) Pool();
    pool->up_malloc = SuiteSparse_config.malloc_func;
    pool->up_realloc = SuiteSparse_config.realloc_func;
    pool->up_free = SuiteSparse_config.free_func;
    pool->stats.installed = true;
    g_pool = pool;
    SuiteSparse_config.malloc_func = pool_malloc;
    SuiteSparse_config.calloc_func = pool_calloc;
    SuiteSparse_config.realloc_func = pool_realloc;
    SuiteSparse_config.free_func = pool_free;
  });
}

SuiteSparsePoolStatistics suitesparse_memory_pool_statistics() {
  if (!g_pool) return {};
  const std::lock_guard<std::mutex> lock(g_pool->mutex);
  return g_pool->stats;
}

std::size_t trim_suitesparse_memory_pool() {
  if (!g_pool) return 0;
  Pool& pool = *g_pool;
  std::array<void*, k_max_class + 1> lists{};
  {
    const std::lock_guard<std::mutex> lock(pool.mutex);
    lists = pool.free_list;
    pool.free_list.fill(nullptr);
    pool.stats.cached_blocks = 0;
    pool.stats.cached_bytes = 0;
  }
  std::size_t released = 0;
  for (unsigned c = k_min_class; c <= k_max_class; ++c) {
    for (void* p = lists[c]; p;) {
      void* next = nullptr;
      std::memcpy(&next, p, sizeof(void*));
      header_of(p)->magic = 0;
      pool.up_free(header_of(p));
      released += capacity_of(c);
      p = next;
    }
  }
  return released;
}

}  // namespace isoneedle::host
