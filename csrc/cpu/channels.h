// The per-hit channel loops of the compositing kernels, specialised by channel count class: D = 1
// .. 4 are compile-time (RGB, RGBA and depth renders are unrolled scalar code), any other D runs in
// blocks of vectors with a scalar tail. The channel count stays a run-time argument of
// the ops; only the loop shape is chosen here.
#pragma once

#include <cstdint>

#include "cpu/lanes.h"

namespace geal_splat {
namespace cpu {
inline namespace GEAL_SPLAT_ISA_NS {

// Elements of T in one 64-byte block (a cache line: the rows of the forward's tile accumulator are
// padded to it; one AVX-512 register, two AVX2 registers, four SSE2 registers).
template <typename T>
constexpr int kBlock = int(64 / sizeof(T));

// out[d] += w * c[d] for d < D; kD > 0 fixes D = kD at compile time.
template <typename T, int kD>
inline void channels_axpy(T* __restrict out, const T* __restrict c, T w, int64_t D) {
  if constexpr (kD > 0) {
    for (int d = 0; d < kD; ++d) out[d] += w * c[d];
  } else {
    constexpr int V = kBlock<T>;
    int64_t d = 0;
    for (; d + V <= D; d += V) {
#pragma omp simd
      for (int j = 0; j < V; ++j) out[d + j] += w * c[d + j];
    }
    for (; d < D; ++d) out[d] += w * c[d];
  }
}

// Returns g . c over D channels and adds w * g to vc.
template <typename T, int kD>
inline T channels_dot_axpy(const T* __restrict g, const T* __restrict c, T* __restrict vc, T w, int64_t D) {
  if constexpr (kD > 0) {
    T gc = 0;
    for (int d = 0; d < kD; ++d) {
      gc += g[d] * c[d];
      vc[d] += w * g[d];
    }
    return gc;
  } else {
    // Lane-wise partial sums in a vector, reduced once at the end (GCC's own `omp simd reduction`
    // ends in a serial chain of scalar adds, which dominated the backward for wide features).
    // One register of lanes: a wider vector-extension type is lowered through the stack.
    constexpr int V = int(kSimdBytes / sizeof(T));
    using L = Lanes<T, V>;
    typename L::V part = L::broadcast(T(0));
    int64_t d = 0;
    for (; d + V <= D; d += V) {
      const typename L::V gv = L::load(g + d);
      part += gv * L::load(c + d);
      L::store(vc + d, L::load(vc + d) + w * gv);
    }
    T gc = horizontal_sum<T, V>(part);
    for (; d < D; ++d) {
      gc += g[d] * c[d];
      vc[d] += w * g[d];
    }
    return gc;
  }
}

// Runs f.template operator()<kD>() with kD = D for D in 1..4, else kD = 0 (run-time D, including 0).
template <typename F>
inline void dispatch_channels(int64_t D, F&& f) {
  switch (D) {
    case 1: f.template operator()<1>(); break;
    case 2: f.template operator()<2>(); break;
    case 3: f.template operator()<3>(); break;
    case 4: f.template operator()<4>(); break;
    default: f.template operator()<0>(); break;
  }
}

}  // namespace GEAL_SPLAT_ISA_NS
}  // namespace cpu
}  // namespace geal_splat
