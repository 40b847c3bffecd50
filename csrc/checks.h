// Argument checks shared by the op drivers: a direct call of a geal_splat op with bad tensors
// raises a RuntimeError naming the argument instead of reading out of bounds.
#pragma once

#include <ATen/ATen.h>
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>

#include <atomic>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

namespace geal_splat {

inline void check_cpu_float(const at::Tensor& t, const char* name, at::ScalarType dtype) {
  TORCH_CHECK(t.defined(), name, " is undefined");
  TORCH_CHECK(t.device().is_cpu(), name, " must be a CPU tensor (geal_splat is CPU only), got ", t.device());
  TORCH_CHECK(t.scalar_type() == dtype, name, " must have dtype ", dtype, " like the other inputs, got ", t.scalar_type());
}

inline void check_shape(const at::Tensor& t, const char* name, const std::vector<int64_t>& shape) {
  TORCH_CHECK(t.sizes().vec() == shape, name, " must have shape ", at::IntArrayRef(shape), ", got ", t.sizes());
}

template <typename T>
inline bool any_non_finite(const T* p, int64_t begin, int64_t end) {
  const T big = std::numeric_limits<T>::max();
  int found = 0;
#pragma omp simd reduction(| : found)
  for (int64_t i = begin; i < end; ++i) found |= !(std::abs(p[i]) <= big);  // NaN compares false
  return found != 0;
}

// One pass over the raw values (at::isfinite(t).all() allocates a mask and costs several ops,
// which is most of the time of a small render). Float tensors only.
inline bool all_finite(const at::Tensor& t) {
  if (t.numel() == 0) return true;
  const at::Tensor c = t.contiguous();
  std::atomic<bool> bad{false};
  AT_DISPATCH_FLOATING_TYPES(c.scalar_type(), "check_finite", [&] {
    const scalar_t* p = c.data_ptr<scalar_t>();
    at::parallel_for(0, c.numel(), int64_t(1) << 18, [&](int64_t b, int64_t e) {
      if (any_non_finite(p, b, e)) bad = true;
    });
  });
  return !bad;
}

inline void check_finite(const at::Tensor& t, const char* name) {
  TORCH_CHECK(all_finite(t), name, " contains NaN or Inf");
}

// The parallel loop handed to the torch-free kernels: at::parallel_for honours torch.set_num_threads.
struct AtParallelFor {
  template <typename F>
  void operator()(int64_t n, int64_t grain, F&& fn) const {
    if (n <= 0) return;
    at::parallel_for(0, n, grain, [&](int64_t b, int64_t e) { fn(b, e); });
  }
};

}  // namespace geal_splat
