// Argument checks shared by the op drivers: a direct call of a geal_splat op with bad tensors
// raises a RuntimeError naming the argument instead of reading out of bounds.
#pragma once

#include <ATen/ATen.h>
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>

#include <algorithm>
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

// Largest output a render may have, in elements: the render, the alphas and the top-K ids and
// weights of all I images together, I x H x W x (D' + 1 + 2K) (2^31 elements: 8 GiB of float32).
// Checked before anything is allocated (a height of 2^31 used to allocate gigabytes first).
constexpr int64_t kMaxOutputElements = int64_t(1) << 31;

// I images of width x height with `per_pixel` output elements each (the same count as above).
inline void check_output_size(int64_t I, int64_t width, int64_t height, int64_t per_pixel) {
  // In long double: the product of four int64 may overflow int64 (exact enough for the comparison).
  const long double n = static_cast<long double>(I) * width * height * per_pixel;
  TORCH_CHECK(n <= static_cast<long double>(kMaxOutputElements), "output too large: ", I, " images x ", height, " x ",
              width, " pixels x ", per_pixel, " values (render channels + alpha + 2 x topk) = ",
              static_cast<double>(n), " elements, more than the limit of 2^31 = ", kMaxOutputElements);
}

// Relative tolerance of the covariance check below.
constexpr double kCovarianceTolerance = 1e-5;

// Index of the first 3x3 matrix of c[0 .. 9n) that is not symmetric positive semi-definite within
// the tolerance, or -1. With s = the largest |diagonal| of a matrix: |c_ij - c_ji| <= tol s for the
// off-diagonal pairs, and, for the symmetrised matrix, every principal minor of order k (the
// diagonal, the three 2x2 and the determinant) >= -tol s^k. Semi-definite: a flat Gaussian (a zero
// scale) is valid, as it is with quats and scales; eps2d regularises its 2D footprint.
template <typename T>
inline int64_t first_bad_covariance(const T* c, int64_t n, double tol = kCovarianceTolerance) {
  for (int64_t k = 0; k < n; ++k) {
    const T* m = c + 9 * k;
    const double a = m[0], e = m[4], i = m[8];
    const double s = std::max(std::abs(a), std::max(std::abs(e), std::abs(i)));
    const double b = 0.5 * (double(m[1]) + m[3]), cc = 0.5 * (double(m[2]) + m[6]), f = 0.5 * (double(m[5]) + m[7]);
    const double ts = tol * s;
    bool ok = std::abs(double(m[1]) - m[3]) <= ts && std::abs(double(m[2]) - m[6]) <= ts &&
              std::abs(double(m[5]) - m[7]) <= ts;
    ok = ok && a >= -ts && e >= -ts && i >= -ts;
    ok = ok && a * e - b * b >= -ts * s && a * i - cc * cc >= -ts * s && e * i - f * f >= -ts * s;
    const double det = a * (e * i - f * f) - b * (b * i - f * cc) + cc * (b * f - e * cc);
    ok = ok && det >= -ts * s * s;
    if (!ok) return k;  // NaN fails every comparison too
  }
  return -1;
}

// The same on a float tensor [..., 3, 3] (contiguous or not); -1 when every matrix passes.
inline int64_t first_bad_covariance(const at::Tensor& t) {
  const at::Tensor c = t.contiguous();
  int64_t bad = -1;
  AT_DISPATCH_FLOATING_TYPES(c.scalar_type(), "first_bad_covariance",
                             [&] { bad = first_bad_covariance(c.data_ptr<scalar_t>(), c.numel() / 9); });
  return bad;
}

inline void check_covariances(const at::Tensor& t, const char* name) {
  const int64_t bad = first_bad_covariance(t);
  TORCH_CHECK(bad < 0, name, " must hold symmetric positive semi-definite 3x3 matrices (relative tolerance ",
              kCovarianceTolerance, "); matrix ", bad, " (flat index over the leading dims) is ",
              t.reshape({-1, 3, 3})[bad]);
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
