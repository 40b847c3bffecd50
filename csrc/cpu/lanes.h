// Fixed-width SIMD lanes through the GCC/Clang vector extension (vector_size), for the one loop
// that must vectorise: a tile row of the blend. Auto-vectorisation of that loop proved fragile
// (GCC 12 drops the vector version of the row loop after partial redundancy elimination), while a
// vector type compiles to the widest registers -march allows, on any target, with no intrinsics.
#pragma once

#include <cstdint>
#include <cstring>

#if defined(__AVX512F__) && defined(__AVX512DQ__) && defined(__AVX512VL__)
#include <immintrin.h>
#define GEAL_SPLAT_AVX512_COMPRESS 1
#endif

namespace geal_splat {
namespace cpu {

template <typename T>
struct LaneInt;
template <>
struct LaneInt<float> {
  using type = int32_t;
};
template <>
struct LaneInt<double> {
  using type = int64_t;
};

// W lanes of T, and the matching integer lanes (what comparisons return: -1 true, 0 false).
template <typename T, int W>
struct Lanes {
  using I = typename LaneInt<T>::type;
  typedef T V __attribute__((vector_size(W * sizeof(T))));
  typedef I M __attribute__((vector_size(W * sizeof(T))));

  static V load(const T* p) {
    V v;
    std::memcpy(&v, p, sizeof(V));
    return v;
  }
  static void store(T* p, V v) { std::memcpy(p, &v, sizeof(V)); }
  static V broadcast(T x) {
    V v = {};
    return v + x;
  }
  static V iota() {
    T a[W];
    for (int i = 0; i < W; ++i) a[i] = T(i);
    return load(a);
  }
  static M to_int(V v) { return __builtin_convertvector(v, M); }
  static M int_iota() {
    I a[W];
    for (int i = 0; i < W; ++i) a[i] = I(i);
    M m;
    std::memcpy(&m, a, sizeof(M));
    return m;
  }
  static V bits_to_value(M m) {
    V v;
    std::memcpy(&v, &m, sizeof(V));
    return v;
  }
};

// Sum of the lanes of v (a halving tree; one reduce instruction sequence with AVX-512).
template <typename T, int W>
inline T horizontal_sum(typename Lanes<T, W>::V v) {
#if defined(GEAL_SPLAT_AVX512_COMPRESS)
  if constexpr (W * sizeof(T) == 64) {
    // Halving with extracts (GCC 12's _mm512_reduce_add_* trip -Wmaybe-uninitialized).
    if constexpr (sizeof(T) == 4) {
      __m512 x;
      std::memcpy(&x, &v, 64);
      const __m256 s8 = _mm256_add_ps(_mm512_castps512_ps256(x), _mm512_extractf32x8_ps(x, 1));
      const __m128 s4 = _mm_add_ps(_mm256_castps256_ps128(s8), _mm256_extractf128_ps(s8, 1));
      const __m128 s2 = _mm_add_ps(s4, _mm_movehl_ps(s4, s4));
      return _mm_cvtss_f32(_mm_add_ss(s2, _mm_movehdup_ps(s2)));
    } else {
      __m512d x;
      std::memcpy(&x, &v, 64);
      const __m256d s4 = _mm256_add_pd(_mm512_castpd512_pd256(x), _mm512_extractf64x4_pd(x, 1));
      const __m128d s2 = _mm_add_pd(_mm256_castpd256_pd128(s4), _mm256_extractf128_pd(s4, 1));
      return _mm_cvtsd_f64(_mm_add_sd(s2, _mm_unpackhi_pd(s2, s2)));
    }
  }
#endif
  T a[W];
  std::memcpy(a, &v, sizeof(a));
  for (int half = W / 2; half >= 1; half /= 2)
    for (int j = 0; j < half; ++j) a[j] += a[j + half];
  return a[0];
}

// Number of true lanes of m (lanes are -1 where true).
template <typename T, int W>
inline int count_true(typename Lanes<T, W>::M m) {
#if defined(GEAL_SPLAT_AVX512_COMPRESS)
  constexpr int kBytes = int(W * sizeof(T));
  if constexpr (kBytes % 64 == 0) {
    const char* km = reinterpret_cast<const char*>(&m);
    int c = 0;
    for (int b = 0; b < kBytes; b += 64) {
      const __m512i v = _mm512_loadu_si512(km + b);
      if constexpr (sizeof(T) == 4)
        c += __builtin_popcount(unsigned(_mm512_movepi32_mask(v)));
      else
        c += __builtin_popcount(unsigned(_mm512_movepi64_mask(v)));
    }
    return c;
  }
#endif
  int n = 0;
  for (int i = 0; i < W; ++i) n -= int(m[i]);
  return n;
}

// Writes the lanes of each value vector where `keep` is true, in lane order, to the matching
// output (no lane is written past the kept ones) and returns how many were kept. This is the
// hit compaction of the blend; with AVX-512 it is a compress-store per 64 bytes (a scalar loop
// over lanes, through memory, cost more than all the arithmetic of the row).
template <typename T, int W>
inline int compress_lanes(typename Lanes<T, W>::M keep, typename Lanes<T, W>::M ints,
                          typename LaneInt<T>::type* __restrict out_ints, typename Lanes<T, W>::V a,
                          T* __restrict out_a, typename Lanes<T, W>::V b, T* __restrict out_b) {
  using I = typename LaneInt<T>::type;
#if defined(GEAL_SPLAT_AVX512_COMPRESS)
  constexpr int kBytes = int(W * sizeof(T));
  if constexpr (kBytes % 64 == 0 || kBytes == 32) {
    constexpr int kChunk = kBytes % 64 == 0 ? 64 : 32;
    constexpr int kPer = kChunk / int(sizeof(T));
    const char* km = reinterpret_cast<const char*>(&keep);
    const char* ki = reinterpret_cast<const char*>(&ints);
    const char* ka = reinterpret_cast<const char*>(&a);
    const char* kb = reinterpret_cast<const char*>(&b);
    int n = 0;
    for (int c = 0; c < kBytes; c += kChunk) {
      if constexpr (kChunk == 64 && sizeof(T) == 4) {
        const __mmask16 k = _mm512_movepi32_mask(_mm512_loadu_si512(km + c));
        _mm512_mask_compressstoreu_epi32(out_ints + n, k, _mm512_loadu_si512(ki + c));
        _mm512_mask_compressstoreu_ps(out_a + n, k, _mm512_loadu_ps(reinterpret_cast<const float*>(ka + c)));
        _mm512_mask_compressstoreu_ps(out_b + n, k, _mm512_loadu_ps(reinterpret_cast<const float*>(kb + c)));
        n += __builtin_popcount(unsigned(k));
      } else if constexpr (kChunk == 64) {
        const __mmask8 k = _mm512_movepi64_mask(_mm512_loadu_si512(km + c));
        _mm512_mask_compressstoreu_epi64(out_ints + n, k, _mm512_loadu_si512(ki + c));
        _mm512_mask_compressstoreu_pd(out_a + n, k, _mm512_loadu_pd(reinterpret_cast<const double*>(ka + c)));
        _mm512_mask_compressstoreu_pd(out_b + n, k, _mm512_loadu_pd(reinterpret_cast<const double*>(kb + c)));
        n += __builtin_popcount(unsigned(k));
      } else if constexpr (sizeof(T) == 4) {
        const __mmask8 k = _mm256_movepi32_mask(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(km + c)));
        _mm256_mask_compressstoreu_epi32(out_ints + n, k, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(ki + c)));
        _mm256_mask_compressstoreu_ps(out_a + n, k, _mm256_loadu_ps(reinterpret_cast<const float*>(ka + c)));
        _mm256_mask_compressstoreu_ps(out_b + n, k, _mm256_loadu_ps(reinterpret_cast<const float*>(kb + c)));
        n += __builtin_popcount(unsigned(k));
      } else {
        const __mmask8 k = _mm256_movepi64_mask(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(km + c)));
        _mm256_mask_compressstoreu_epi64(out_ints + n, k, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(ki + c)));
        _mm256_mask_compressstoreu_pd(out_a + n, k, _mm256_loadu_pd(reinterpret_cast<const double*>(ka + c)));
        _mm256_mask_compressstoreu_pd(out_b + n, k, _mm256_loadu_pd(reinterpret_cast<const double*>(kb + c)));
        n += __builtin_popcount(unsigned(k));
      }
      (void)kPer;
    }
    return n;
  }
#endif
  int n = 0;
  for (int i = 0; i < W; ++i) {
    if (!keep[i]) continue;
    out_ints[n] = I(ints[i]);
    out_a[n] = a[i];
    out_b[n] = b[i];
    ++n;
  }
  return n;
}

}  // namespace cpu
}  // namespace geal_splat
