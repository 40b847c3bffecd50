// Argument checks shared by the op drivers: a direct call of a geal_splat op with bad tensors
// raises a RuntimeError naming the argument instead of reading out of bounds.
#pragma once

#include <ATen/ATen.h>
#include <ATen/Parallel.h>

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

inline void check_finite(const at::Tensor& t, const char* name) {
  if (t.numel() == 0) return;
  TORCH_CHECK(at::isfinite(t).all().item<bool>(), name, " contains NaN or Inf");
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
