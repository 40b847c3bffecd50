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

#if defined(GEAL_SPLAT_AVX512_COMPRESS)
// The AVX-512 forms of the mask operations below, for a lane vector of kBytes = 32 or 64 bytes and
// lanes of kLane = 4 or 8 bytes (the widths the blend uses). Value lanes are moved as lane-wide
// integers, so one compress serves float, double and index vectors alike.
namespace avx512 {

template <int kBytes, int kLane>
inline unsigned mask_bits(const void* m) {  // bit i set where lane i of the mask is true (-1)
  if constexpr (kBytes == 64) {
    const __m512i v = _mm512_loadu_si512(m);
    if constexpr (kLane == 4) return _mm512_movepi32_mask(v);
    else return _mm512_movepi64_mask(v);
  } else {
    const __m256i v = _mm256_loadu_si256(static_cast<const __m256i*>(m));
    if constexpr (kLane == 4) return _mm256_movepi32_mask(v);
    else return _mm256_movepi64_mask(v);
  }
}

// Stores the lanes of v selected by bits k to the front of out, then zeros up to the full width.
template <int kBytes, int kLane>
inline void compress(void* out, const void* v, unsigned k) {
  if constexpr (kBytes == 64) {
    const __m512i x = _mm512_loadu_si512(v);
    if constexpr (kLane == 4) _mm512_storeu_si512(out, _mm512_maskz_compress_epi32(__mmask16(k), x));
    else _mm512_storeu_si512(out, _mm512_maskz_compress_epi64(__mmask8(k), x));
  } else {
    const __m256i x = _mm256_loadu_si256(static_cast<const __m256i*>(v));
    __m256i* o = static_cast<__m256i*>(out);
    if constexpr (kLane == 4) _mm256_storeu_si256(o, _mm256_maskz_compress_epi32(__mmask8(k), x));
    else _mm256_storeu_si256(o, _mm256_maskz_compress_epi64(__mmask8(k), x));
  }
}

}  // namespace avx512

// Whether the AVX-512 forms apply to W lanes of T.
template <typename T, int W>
constexpr bool kAvx512Lanes = W * sizeof(T) == 32 || W * sizeof(T) == 64;
#endif

// v[i] = base[idx[i]] for the W indices at idx (int32 or int64): the per-pixel state a hit list
// addresses. One gather instruction for 8 doubles or 8 floats with AVX-512.
template <typename T, int W, typename Idx>
inline typename Lanes<T, W>::V gather(const T* base, const Idx* idx) {
  using L = Lanes<T, W>;
#if defined(GEAL_SPLAT_AVX512_COMPRESS)
  if constexpr (W == 8) {
    typename L::V v;
    if constexpr (sizeof(T) == 8) {
      __m512d g;
      if constexpr (sizeof(Idx) == 4) g = _mm512_i32gather_pd(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(idx)), base, 8);
      else g = _mm512_i64gather_pd(_mm512_loadu_si512(idx), base, 8);
      std::memcpy(&v, &g, sizeof(v));
    } else {
      __m256 g;
      if constexpr (sizeof(Idx) == 4) g = _mm256_i32gather_ps(base, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(idx)), 4);
      else g = _mm512_i64gather_ps(_mm512_loadu_si512(idx), base, 4);
      std::memcpy(&v, &g, sizeof(v));
    }
    return v;
  }
#endif
  T a[W];
  for (int i = 0; i < W; ++i) a[i] = base[idx[i]];
  return L::load(a);
}

// base[idx[i]] = v[i], lanes in increasing order (a repeated index keeps the last lane's value).
template <int W, typename Idx>
inline void scatter(double* base, const Idx* idx, typename Lanes<double, W>::V v) {
#if defined(GEAL_SPLAT_AVX512_COMPRESS)
  if constexpr (W == 8) {
    __m512d x;
    std::memcpy(&x, &v, sizeof(x));
    if constexpr (sizeof(Idx) == 4) _mm512_i32scatter_pd(base, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(idx)), x, 8);
    else _mm512_i64scatter_pd(base, _mm512_loadu_si512(idx), x, 8);
    return;
  }
#endif
  for (int i = 0; i < W; ++i) base[idx[i]] = v[i];
}

// Whether any lane of m is true.
template <typename T, int W>
inline bool any_true(typename Lanes<T, W>::M m) {
#if defined(GEAL_SPLAT_AVX512_COMPRESS)
  if constexpr (kAvx512Lanes<T, W>) return avx512::mask_bits<W * sizeof(T), sizeof(T)>(&m) != 0;
#endif
  typename LaneInt<T>::type acc = 0;
  for (int i = 0; i < W; ++i) acc |= m[i];
  return acc != 0;
}

// Number of true lanes of m (lanes are -1 where true).
template <typename T, int W>
inline int count_true(typename Lanes<T, W>::M m) {
#if defined(GEAL_SPLAT_AVX512_COMPRESS)
  if constexpr (kAvx512Lanes<T, W>) return __builtin_popcount(avx512::mask_bits<W * sizeof(T), sizeof(T)>(&m));
#endif
  int n = 0;
  for (int i = 0; i < W; ++i) n -= int(m[i]);
  return n;
}

// Writes the lanes of each value vector where `keep` is true, in lane order, to the front of the
// matching output and returns how many were kept. Up to W lanes past the kept ones may be written
// too (scratch: outputs need W elements of slack). This is the hit compaction of the blend; with
// AVX-512 it is a register compress plus a plain store (a compress straight to memory is
// microcoded and slow on Intel cores; a scalar loop over lanes cost more than the whole row).
template <typename T, int W>
inline int compress_lanes(typename Lanes<T, W>::M keep, typename Lanes<T, W>::M ints,
                          typename LaneInt<T>::type* __restrict out_ints, typename Lanes<T, W>::V a,
                          T* __restrict out_a, typename Lanes<T, W>::V b, T* __restrict out_b) {
  using I = typename LaneInt<T>::type;
#if defined(GEAL_SPLAT_AVX512_COMPRESS)
  if constexpr (kAvx512Lanes<T, W>) {
    constexpr int kBytes = int(W * sizeof(T)), kLane = int(sizeof(T));
    const unsigned k = avx512::mask_bits<kBytes, kLane>(&keep);
    avx512::compress<kBytes, kLane>(out_ints, &ints, k);
    avx512::compress<kBytes, kLane>(out_a, &a, k);
    avx512::compress<kBytes, kLane>(out_b, &b, k);
    return __builtin_popcount(k);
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
