// Allocation of large op outputs (renders and their gradients are up to hundreds of MB).
//
// Why: a fresh large buffer is mapped on first touch one 4 KiB page at a time, and for a GEAL
// batch (96 renders of 112 x 112 x 65 floats, 313 MB) those page faults cost more than the blend
// itself. Asking for transparent huge pages on the buffer (a hint, like PyTorch's own
// THP_MEM_ALLOC_ENABLE, but only for these buffers) makes the first touch about twice as fast
// where the kernel allows it ("madvise" or "always" in /sys/kernel/mm/transparent_hugepage).
#pragma once

#include <ATen/ATen.h>

#include <cstdint>

#if defined(__linux__)
#include <sys/mman.h>
#endif

namespace geal_splat {

inline at::Tensor empty_large(at::IntArrayRef sizes, const at::TensorOptions& options) {
  at::Tensor t = at::empty(sizes, options);
#if defined(__linux__) && defined(MADV_HUGEPAGE)
  constexpr uintptr_t kHuge = uintptr_t(2) << 20;
  const uintptr_t begin = reinterpret_cast<uintptr_t>(t.data_ptr());
  const uintptr_t bytes = t.nbytes();
  if (bytes >= 8 * kHuge) {
    const uintptr_t lo = (begin + kHuge - 1) & ~(kHuge - 1), hi = (begin + bytes) & ~(kHuge - 1);
    if (hi > lo) (void)madvise(reinterpret_cast<void*>(lo), hi - lo, MADV_HUGEPAGE);  // a hint: errors are harmless
  }
#endif
  return t;
}

}  // namespace geal_splat
