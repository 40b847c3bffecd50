// The pool of large output blocks (see large_alloc.h for why and for the policy).
#include "large_alloc.h"

#include <ATen/EmptyTensor.h>
#include <c10/core/Allocator.h>
#include <c10/util/Exception.h>

#include <algorithm>
#include <cstdlib>
#include <iterator>
#include <list>
#include <mutex>
#include <string>
#include <tuple>

#if defined(__linux__)
#include <sys/mman.h>
#endif

namespace geal_splat {
namespace {

constexpr int64_t kHugePage = int64_t(2) << 20;
constexpr int64_t kDefaultMinBytes = int64_t(16) << 20;
constexpr int64_t kDefaultMaxCachedMB = 1024;

// Asks for transparent huge pages on the whole 2 MiB pages inside [p, p + bytes): a hint, whose
// errors are harmless (a kernel with THP "never" refuses it).
void advise_huge_pages(void* p, int64_t bytes) {
#if defined(__linux__) && defined(MADV_HUGEPAGE)
  const uintptr_t begin = reinterpret_cast<uintptr_t>(p);
  const uintptr_t lo = (begin + kHugePage - 1) & ~uintptr_t(kHugePage - 1);
  const uintptr_t hi = (begin + uintptr_t(bytes)) & ~uintptr_t(kHugePage - 1);
  if (hi > lo) (void)madvise(reinterpret_cast<void*>(lo), hi - lo, MADV_HUGEPAGE);
#else
  (void)p;
  (void)bytes;
#endif
}

int64_t max_cached_from_env() {
  const char* value = std::getenv("GEAL_SPLAT_POOL_MB");
  if (!value || !*value) return kDefaultMaxCachedMB << 20;
  char* end = nullptr;
  const long long mb = std::strtoll(value, &end, 10);
  TORCH_CHECK(end && *end == '\0' && mb >= 0, "GEAL_SPLAT_POOL_MB must be a non-negative integer (MB), got '",
              value, "'");
  return int64_t(mb) << 20;
}

struct Block {
  void* ptr;
  int64_t bytes;  // capacity, a multiple of 2 MiB
};

// The pool, a c10::Allocator so that tensors own their blocks as any CPU tensor owns its memory
// (storage resizable, freed by the last reference). Freed blocks wait in `free_`, the most recently
// freed first; a request takes the smallest free block that fits it with at most a quarter to spare.
class LargeBlockPool final : public c10::Allocator {
 public:
  c10::DataPtr allocate(size_t n) override {
    const int64_t want = std::max<int64_t>(int64_t(n), 1);
    {
      std::lock_guard<std::mutex> lock(mutex_);
      auto best = free_.end();
      for (auto it = free_.begin(); it != free_.end(); ++it)
        if (it->bytes >= want && it->bytes - want <= want / 4 + kHugePage &&
            (best == free_.end() || it->bytes < best->bytes))
          best = it;
      if (best != free_.end()) {
        Block* b = new Block(*best);
        cached_ -= best->bytes;
        free_.erase(best);
        return {b->ptr, b, &LargeBlockPool::release_block, c10::Device(c10::DeviceType::CPU)};
      }
    }
    const int64_t bytes = (want + kHugePage - 1) / kHugePage * kHugePage;
    void* p = std::aligned_alloc(size_t(kHugePage), size_t(bytes));
    TORCH_CHECK(p, "geal_splat: out of memory allocating ", bytes, " bytes for an op output");
    advise_huge_pages(p, bytes);
    Block* b = new Block{p, bytes};
    return {p, b, &LargeBlockPool::release_block, c10::Device(c10::DeviceType::CPU)};
  }

  void copy_data(void* dest, const void* src, std::size_t count) const override {
    default_copy_data(dest, src, count);
  }

  int64_t release_all() {
    std::list<Block> gone;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      gone.swap(free_);
      cached_ = 0;
    }
    int64_t bytes = 0;
    for (const Block& b : gone) {
      bytes += b.bytes;
      std::free(b.ptr);
    }
    return bytes;
  }

  int64_t cached() {
    std::lock_guard<std::mutex> lock(mutex_);
    return cached_;
  }

  std::tuple<int64_t, int64_t> configure(int64_t min_bytes, int64_t max_cached) {
    std::tuple<int64_t, int64_t> previous;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      previous = {min_bytes_, max_cached_};
      if (min_bytes >= 0) min_bytes_ = min_bytes;
      if (max_cached >= 0) max_cached_ = max_cached;
    }
    trim();
    return previous;
  }

  bool serves(int64_t bytes) {
    std::lock_guard<std::mutex> lock(mutex_);
    return max_cached_ > 0 && bytes >= min_bytes_;
  }

  static LargeBlockPool& instance() {
    // Never destroyed: tensors that outlive static destruction at exit still free into it.
    static LargeBlockPool* pool = new LargeBlockPool();
    return *pool;
  }

 private:
  LargeBlockPool() : max_cached_(max_cached_from_env()) {}

  static void release_block(void* ctx) {
    Block* b = static_cast<Block*>(ctx);
    LargeBlockPool& pool = instance();
    {
      std::lock_guard<std::mutex> lock(pool.mutex_);
      if (b->bytes <= pool.max_cached_) {
        pool.free_.push_front(*b);
        pool.cached_ += b->bytes;
        delete b;
        b = nullptr;
      }
    }
    if (b) {  // larger than the whole cache: straight back to the system
      std::free(b->ptr);
      delete b;
    }
    pool.trim();
  }

  // Frees the least recently freed blocks until the cache fits max_cached_.
  void trim() {
    std::list<Block> gone;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      while (cached_ > max_cached_ && !free_.empty()) {
        cached_ -= free_.back().bytes;
        gone.splice(gone.begin(), free_, std::prev(free_.end()));
      }
    }
    for (const Block& b : gone) std::free(b.ptr);
  }

  std::mutex mutex_;
  std::list<Block> free_;
  int64_t cached_ = 0;
  int64_t min_bytes_ = kDefaultMinBytes;
  int64_t max_cached_;
};

}  // namespace

at::Tensor empty_large(at::IntArrayRef sizes, const at::TensorOptions& options) {
  int64_t numel = 1;
  for (const int64_t s : sizes) numel *= s;
  const int64_t bytes = numel * int64_t(options.dtype().itemsize());
  LargeBlockPool& pool = LargeBlockPool::instance();
  if (options.device().is_cpu() && pool.serves(bytes)) {
    return at::Tensor(at::detail::empty_generic(sizes, &pool, c10::DispatchKeySet(c10::DispatchKey::CPU),
                                                c10::typeMetaToScalarType(options.dtype()), c10::nullopt));
  }
  at::Tensor t = at::empty(sizes, options);
  if (bytes >= 8 * kHugePage) advise_huge_pages(t.data_ptr(), bytes);
  return t;
}

int64_t release_cached_memory() { return LargeBlockPool::instance().release_all(); }

int64_t cached_memory_bytes() { return LargeBlockPool::instance().cached(); }

std::tuple<int64_t, int64_t> configure_memory_pool(int64_t min_bytes, int64_t max_cached_bytes) {
  return LargeBlockPool::instance().configure(min_bytes, max_cached_bytes);
}

}  // namespace geal_splat
