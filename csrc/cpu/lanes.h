// Fixed-width SIMD lanes through the GCC/Clang vector extension (vector_size), for the loops that
// must vectorise: a tile row of the blend and the backward's per-hit geometry. Auto-vectorisation of
// those loops proved fragile (GCC 12 drops the vector version of the row loop after partial
// redundancy elimination).
//
// The width follows the target (simd_target.h): 64 bytes with AVX-512, 32 with AVX2, 16 with SSE2
// or NEON. A vector wider than the target's registers is not a register: GCC lowers several of its
// operations (lane extraction, masks, conversions) lane by lane through the stack, which made the
// 64-byte build slower on AVX2 than a plain scalar rasterizer. Arithmetic, comparisons and selects of
// the vector extension compile to single instructions at the native width; the mask operations,
// compaction, gathers, scatters and reductions below use the target's intrinsics instead, with a
// scalar form for targets without them (aarch64).
#pragma once

#include <array>
#include <cstdint>
#include <cstring>

#include "cpu/simd_target.h"

namespace geal_splat {
namespace cpu {
inline namespace GEAL_SPLAT_ISA_NS {

// Bytes of one vector register of the target.
constexpr int kSimdBytes = GEAL_SPLAT_ISA_LEVEL == 3 ? 64 : GEAL_SPLAT_ISA_LEVEL == 2 ? 32 : 16;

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
  static M load_int(const I* p) {
    M m;
    std::memcpy(&m, p, sizeof(M));
    return m;
  }
  static V bits_to_value(M m) { return __builtin_bit_cast(V, m); }
  static M value_to_bits(V v) { return __builtin_bit_cast(M, v); }
  // Small non-negative integer lanes (0 <= m < 2^22 for float, < 2^51 for double) as values: a
  // plain conversion for int32, and for int64 the exponent trick (int64 to double has no
  // instruction before AVX-512DQ, and GCC would convert lane by lane).
  static V small_int_to_value(M m) {
    if constexpr (sizeof(T) == 4) {
      return __builtin_convertvector(m, V);
    } else {
      const M magic = M{} + I(0x4330000000000000);  // the bits of 2^52
      return bits_to_value(m | magic) - T(4503599627370496.0);
    }
  }
};

// Float lanes that the backward's per-hit geometry loads at once: half a register of float (whose
// double widening fills one register), at least one 16-byte vector.
template <typename T>
constexpr int kGeomLanes = kSimdBytes / 8 < int(16 / sizeof(T)) ? int(16 / sizeof(T)) : kSimdBytes / 8;
// Double lanes of its arithmetic: one register (with SSE2 the 4 float lanes are widened in halves).
template <typename T>
constexpr int kGeomDoubleLanes = GEAL_SPLAT_ISA_LEVEL == 1 ? 2 : kGeomLanes<T>;

namespace simd_detail {

// Number of set bits of k < 2^8 (SSE2 has no popcnt; the compaction's masks have at most 8 bits).
inline int popcount8(unsigned k) {
#if GEAL_SPLAT_ISA_LEVEL >= 2 || GEAL_SPLAT_ISA_LEVEL == 0
  return __builtin_popcount(k);
#else
  constexpr uint64_t kNibble = 0x4332322132212110ull;  // popcount of 0..15, a nibble each
  return int((kNibble >> (4 * (k & 15))) & 15) + int((kNibble >> (4 * ((k >> 4) & 15))) & 15);
#endif
}

#if GEAL_SPLAT_ISA_LEVEL == 2
// Left-pack permutations for the AVX2 compaction, eight 3-bit lane indices per entry: entry k of
// kLeftPack32 moves the 32-bit lanes set in k (8 bits) to the front, in order; kLeftPack64 does the
// same for the four 64-bit lanes of k (4 bits), as pairs of 32-bit lanes.
constexpr std::array<uint32_t, 256> left_pack_table32() {
  std::array<uint32_t, 256> t{};
  for (unsigned k = 0; k < 256; ++k) {
    uint32_t e = 0;
    int n = 0;
    for (int i = 0; i < 8; ++i)
      if (k & (1u << i)) e |= uint32_t(i) << (3 * n++);
    t[k] = e;
  }
  return t;
}
constexpr std::array<uint32_t, 16> left_pack_table64() {
  std::array<uint32_t, 16> t{};
  for (unsigned k = 0; k < 16; ++k) {
    uint32_t e = 0;
    int n = 0;
    for (int i = 0; i < 4; ++i)
      if (k & (1u << i)) {
        e |= uint32_t(2 * i) << (3 * n++);
        e |= uint32_t(2 * i + 1) << (3 * n++);
      }
    t[k] = e;
  }
  return t;
}
inline constexpr std::array<uint32_t, 256> kLeftPack32 = left_pack_table32();
inline constexpr std::array<uint32_t, 16> kLeftPack64 = left_pack_table64();

// The permutevar8x32 control of a table entry.
inline __m256i left_pack_control(uint32_t entry) {
  return _mm256_and_si256(_mm256_srlv_epi32(_mm256_set1_epi32(int(entry)), _mm256_setr_epi32(0, 3, 6, 9, 12, 15, 18, 21)),
                          _mm256_set1_epi32(7));
}
#endif

}  // namespace simd_detail

// Bit i set where lane i of m is true (-1).
template <typename T, int W>
inline unsigned mask_bits(typename Lanes<T, W>::M m) {
  [[maybe_unused]] constexpr int kBytes = int(W * sizeof(T));
#if GEAL_SPLAT_ISA_LEVEL == 3
  if constexpr (kBytes == 64) {
    if constexpr (sizeof(T) == 4) return _mm512_movepi32_mask(reinterpret_cast<__m512i&>(m));
    else return _mm512_movepi64_mask(reinterpret_cast<__m512i&>(m));
  }
#endif
#if GEAL_SPLAT_ISA_LEVEL >= 2
  if constexpr (kBytes == 32) {
    if constexpr (sizeof(T) == 4) return unsigned(_mm256_movemask_ps(reinterpret_cast<__m256&>(m)));
    else return unsigned(_mm256_movemask_pd(reinterpret_cast<__m256d&>(m)));
  }
#endif
#if GEAL_SPLAT_ISA_LEVEL >= 1
  if constexpr (kBytes == 16) {
    if constexpr (sizeof(T) == 4) return unsigned(_mm_movemask_ps(reinterpret_cast<__m128&>(m)));
    else return unsigned(_mm_movemask_pd(reinterpret_cast<__m128d&>(m)));
  }
#endif
  unsigned k = 0;
  for (int i = 0; i < W; ++i) k |= unsigned(m[i] != 0) << i;
  return k;
}

// Whether any lane of m is true.
template <typename T, int W>
inline bool any_true(typename Lanes<T, W>::M m) {
  return mask_bits<T, W>(m) != 0;
}

// Number of true lanes of m.
template <typename T, int W>
inline int count_true(typename Lanes<T, W>::M m) {
  if constexpr (W <= 8) return simd_detail::popcount8(mask_bits<T, W>(m));
  else return __builtin_popcount(mask_bits<T, W>(m));
}

// m ? a : b for a mask m whose lanes are all ones or all zeros (a comparison, or &, |, ~ of
// comparisons). The vector extension's ?: cannot assume that and first normalises m with two
// integer compares (m != 0) per select; with AVX2 one blendv reads the lanes' sign bits instead.
// AVX-512 selects through mask registers already; SSE2 and other targets use and / andnot / or.
template <typename T, int W>
inline typename Lanes<T, W>::V select_lanes(typename Lanes<T, W>::M m, typename Lanes<T, W>::V a,
                                            typename Lanes<T, W>::V b) {
#if GEAL_SPLAT_ISA_LEVEL == 3
  return m ? a : b;
#else
  using L = Lanes<T, W>;
#if GEAL_SPLAT_ISA_LEVEL == 2
  if constexpr (sizeof(typename L::V) == 32 && sizeof(T) == 4) {
    return __builtin_bit_cast(typename L::V, _mm256_blendv_ps(__builtin_bit_cast(__m256, b),
                                                              __builtin_bit_cast(__m256, a),
                                                              __builtin_bit_cast(__m256, m)));
  } else if constexpr (sizeof(typename L::V) == 32 && sizeof(T) == 8) {
    return __builtin_bit_cast(typename L::V, _mm256_blendv_pd(__builtin_bit_cast(__m256d, b),
                                                              __builtin_bit_cast(__m256d, a),
                                                              __builtin_bit_cast(__m256d, m)));
  } else {
    return L::bits_to_value((L::value_to_bits(a) & m) | (L::value_to_bits(b) & ~m));
  }
#else
  return L::bits_to_value((L::value_to_bits(a) & m) | (L::value_to_bits(b) & ~m));
#endif
#endif
}

// Sum of the lanes of v: a halving tree of register adds.
template <typename T, int W>
inline T horizontal_sum(typename Lanes<T, W>::V v) {
  [[maybe_unused]] constexpr int kBytes = int(W * sizeof(T));
#if GEAL_SPLAT_ISA_LEVEL >= 1
  __m128 s4;    // float: four partial sums
  __m128d s2;   // double: two partial sums
  if constexpr (sizeof(T) == 4) {
#if GEAL_SPLAT_ISA_LEVEL == 3
    if constexpr (kBytes == 64) {
      const __m512 x = reinterpret_cast<__m512&>(v);
      const __m256 s8 = _mm256_add_ps(_mm512_castps512_ps256(x), _mm512_extractf32x8_ps(x, 1));
      s4 = _mm_add_ps(_mm256_castps256_ps128(s8), _mm256_extractf128_ps(s8, 1));
    }
#endif
#if GEAL_SPLAT_ISA_LEVEL >= 2
    if constexpr (kBytes == 32) {
      const __m256 x = reinterpret_cast<__m256&>(v);
      s4 = _mm_add_ps(_mm256_castps256_ps128(x), _mm256_extractf128_ps(x, 1));
    }
#endif
    if constexpr (kBytes == 16) s4 = reinterpret_cast<__m128&>(v);
    if constexpr (kBytes == 16 || kBytes == 32 || (kBytes == 64 && GEAL_SPLAT_ISA_LEVEL == 3)) {
      const __m128 h = _mm_add_ps(s4, _mm_movehl_ps(s4, s4));
      return _mm_cvtss_f32(_mm_add_ss(h, _mm_shuffle_ps(h, h, 1)));
    }
  } else {
#if GEAL_SPLAT_ISA_LEVEL == 3
    if constexpr (kBytes == 64) {
      const __m512d x = reinterpret_cast<__m512d&>(v);
      const __m256d s = _mm256_add_pd(_mm512_castpd512_pd256(x), _mm512_extractf64x4_pd(x, 1));
      s2 = _mm_add_pd(_mm256_castpd256_pd128(s), _mm256_extractf128_pd(s, 1));
    }
#endif
#if GEAL_SPLAT_ISA_LEVEL >= 2
    if constexpr (kBytes == 32) {
      const __m256d x = reinterpret_cast<__m256d&>(v);
      s2 = _mm_add_pd(_mm256_castpd256_pd128(x), _mm256_extractf128_pd(x, 1));
    }
#endif
    if constexpr (kBytes == 16) s2 = reinterpret_cast<__m128d&>(v);
    if constexpr (kBytes == 16 || kBytes == 32 || (kBytes == 64 && GEAL_SPLAT_ISA_LEVEL == 3))
      return _mm_cvtsd_f64(_mm_add_sd(s2, _mm_unpackhi_pd(s2, s2)));
  }
#endif
  T a[W];
  std::memcpy(a, &v, sizeof(a));
  for (int half = W / 2; half >= 1; half /= 2)
    for (int j = 0; j < half; ++j) a[j] += a[j + half];
  return a[0];
}

// v[i] = base[idx[i]] for the W indices at idx (int32 or int64): the per-pixel state a hit list
// addresses. AVX-512: one gather instruction. AVX2 and SSE2: scalar loads inserted into the
// register (AVX2's gathers are microcoded and slow on the AMD cores this path is for).
template <typename T, int W, typename Idx>
inline typename Lanes<T, W>::V gather(const T* base, const Idx* idx) {
  using L = Lanes<T, W>;
  using V [[maybe_unused]] = typename L::V;
  [[maybe_unused]] constexpr int kBytes = int(W * sizeof(T));
#if GEAL_SPLAT_ISA_LEVEL == 3
  if constexpr (W == 8) {
    if constexpr (sizeof(T) == 8) {
      __m512d g;
      if constexpr (sizeof(Idx) == 4) g = _mm512_i32gather_pd(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(idx)), base, 8);
      else g = _mm512_i64gather_pd(_mm512_loadu_si512(idx), base, 8);
      return reinterpret_cast<V&>(g);
    } else {
      __m256 g;
      if constexpr (sizeof(Idx) == 4) g = _mm256_i32gather_ps(base, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(idx)), 4);
      else g = _mm512_i64gather_ps(_mm512_loadu_si512(idx), base, 4);
      return reinterpret_cast<V&>(g);
    }
  }
#endif
#if GEAL_SPLAT_ISA_LEVEL >= 1
  if constexpr (sizeof(T) == 8 && (kBytes == 16 || (kBytes == 32 && GEAL_SPLAT_ISA_LEVEL >= 2))) {
    const __m128d lo = _mm_loadh_pd(_mm_load_sd(base + idx[0]), base + idx[1]);
    if constexpr (kBytes == 16) {
      return reinterpret_cast<const V&>(lo);
    } else {
#if GEAL_SPLAT_ISA_LEVEL >= 2
      const __m128d hi = _mm_loadh_pd(_mm_load_sd(base + idx[2]), base + idx[3]);
      const __m256d g = _mm256_set_m128d(hi, lo);
      return reinterpret_cast<const V&>(g);
#endif
    }
  }
  if constexpr (sizeof(T) == 4 && kBytes == 16) {
    const __m128 a = _mm_unpacklo_ps(_mm_load_ss(base + idx[0]), _mm_load_ss(base + idx[1]));
    const __m128 b = _mm_unpacklo_ps(_mm_load_ss(base + idx[2]), _mm_load_ss(base + idx[3]));
    const __m128 g = _mm_movelh_ps(a, b);
    return reinterpret_cast<const V&>(g);
  }
#endif
  T a[W];
  for (int i = 0; i < W; ++i) a[i] = base[idx[i]];
  return L::load(a);
}

// base[idx[i]] = v[i], lanes in increasing order (a repeated index keeps the last lane's value).
// AVX-512: one scatter; AVX2 and SSE2: the register's halves stored lane by lane (movlpd / movhpd).
template <int W, typename Idx>
inline void scatter(double* base, const Idx* idx, typename Lanes<double, W>::V v) {
#if GEAL_SPLAT_ISA_LEVEL == 3
  if constexpr (W == 8) {
    const __m512d x = reinterpret_cast<__m512d&>(v);
    if constexpr (sizeof(Idx) == 4) _mm512_i32scatter_pd(base, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(idx)), x, 8);
    else _mm512_i64scatter_pd(base, _mm512_loadu_si512(idx), x, 8);
    return;
  }
#endif
#if GEAL_SPLAT_ISA_LEVEL >= 2
  if constexpr (W == 4) {
    const __m256d x = reinterpret_cast<__m256d&>(v);
    const __m128d lo = _mm256_castpd256_pd128(x), hi = _mm256_extractf128_pd(x, 1);
    _mm_storel_pd(base + idx[0], lo);
    _mm_storeh_pd(base + idx[1], lo);
    _mm_storel_pd(base + idx[2], hi);
    _mm_storeh_pd(base + idx[3], hi);
    return;
  }
#endif
#if GEAL_SPLAT_ISA_LEVEL >= 1
  if constexpr (W == 2) {
    const __m128d x = reinterpret_cast<__m128d&>(v);
    _mm_storel_pd(base + idx[0], x);
    _mm_storeh_pd(base + idx[1], x);
    return;
  }
#endif
  for (int i = 0; i < W; ++i) base[idx[i]] = v[i];
}

// Lanes c * kGeomDoubleLanes .. of a float or double geometry vector (kGeomLanes<T> lanes), as
// doubles: a plain widening where one register holds them all, SSE2's cvtps2pd of a half otherwise.
template <typename T, int c>
inline typename Lanes<double, kGeomDoubleLanes<T>>::V widen(typename Lanes<T, kGeomLanes<T>>::V v) {
  using VD = typename Lanes<double, kGeomDoubleLanes<T>>::V;
  if constexpr (kGeomDoubleLanes<T> == kGeomLanes<T>) {
    static_assert(c == 0);
    if constexpr (sizeof(T) == 8) {
      return v;
    } else {
      // The intrinsics: GCC's generic tuning lowered the AVX2 convertvector to two halves through
      // the stack (vmovhps to memory, vcvtps2pd from it).
#if GEAL_SPLAT_ISA_LEVEL == 3
      const __m512d d = _mm512_cvtps_pd(reinterpret_cast<__m256&>(v));
      return reinterpret_cast<const VD&>(d);
#elif GEAL_SPLAT_ISA_LEVEL == 2
      const __m256d d = _mm256_cvtps_pd(reinterpret_cast<__m128&>(v));
      return reinterpret_cast<const VD&>(d);
#else
      return __builtin_convertvector(v, VD);
#endif
    }
  } else {
#if GEAL_SPLAT_ISA_LEVEL == 1
    static_assert(sizeof(T) == 4 && kGeomLanes<T> == 4 && kGeomDoubleLanes<T> == 2);
    const __m128 x = reinterpret_cast<__m128&>(v);
    const __m128d d = _mm_cvtps_pd(c == 0 ? x : _mm_movehl_ps(x, x));
    return reinterpret_cast<const VD&>(d);
#endif
  }
}

// Writes the lanes of each value vector where `keep` is true, in lane order, to the front of the
// matching output and returns how many were kept. Up to W lanes past the kept ones may be written
// too (scratch: outputs need W elements of slack). This is the hit compaction of the blend:
//  - AVX-512: a register compress plus a plain store (a compress straight to memory is microcoded
//    and slow on Intel cores; a scalar loop over lanes cost more than the whole row);
//  - AVX2: the same through a left-pack permutation (a table lookup by mask, vpermd, a store);
//  - SSE2 (no variable permute): each lane stored at the running count, which grows by the lane's
//    keep bit: branch-free, and the lanes come straight from the register.
template <typename T, int W>
inline int compress_lanes(typename Lanes<T, W>::M keep, typename Lanes<T, W>::M ints,
                          typename LaneInt<T>::type* __restrict out_ints, typename Lanes<T, W>::V a,
                          T* __restrict out_a, typename Lanes<T, W>::V b, T* __restrict out_b) {
  using I = typename LaneInt<T>::type;
  [[maybe_unused]] constexpr int kBytes = int(W * sizeof(T));
  const unsigned k = mask_bits<T, W>(keep);
#if GEAL_SPLAT_ISA_LEVEL == 3
  if constexpr (kBytes == 64) {
    const __mmask16 m = __mmask16(k);
    if constexpr (sizeof(T) == 4) {
      _mm512_storeu_si512(out_ints, _mm512_maskz_compress_epi32(m, reinterpret_cast<__m512i&>(ints)));
      _mm512_storeu_si512(out_a, _mm512_maskz_compress_epi32(m, reinterpret_cast<__m512i&>(a)));
      _mm512_storeu_si512(out_b, _mm512_maskz_compress_epi32(m, reinterpret_cast<__m512i&>(b)));
    } else {
      _mm512_storeu_si512(out_ints, _mm512_maskz_compress_epi64(__mmask8(k), reinterpret_cast<__m512i&>(ints)));
      _mm512_storeu_si512(out_a, _mm512_maskz_compress_epi64(__mmask8(k), reinterpret_cast<__m512i&>(a)));
      _mm512_storeu_si512(out_b, _mm512_maskz_compress_epi64(__mmask8(k), reinterpret_cast<__m512i&>(b)));
    }
    return __builtin_popcount(k);
  }
  if constexpr (kBytes == 32) {
    const __mmask8 m = __mmask8(k);
    auto* oi = reinterpret_cast<__m256i*>(out_ints);
    auto* oa = reinterpret_cast<__m256i*>(out_a);
    auto* ob = reinterpret_cast<__m256i*>(out_b);
    if constexpr (sizeof(T) == 4) {
      _mm256_storeu_si256(oi, _mm256_maskz_compress_epi32(m, reinterpret_cast<__m256i&>(ints)));
      _mm256_storeu_si256(oa, _mm256_maskz_compress_epi32(m, reinterpret_cast<__m256i&>(a)));
      _mm256_storeu_si256(ob, _mm256_maskz_compress_epi32(m, reinterpret_cast<__m256i&>(b)));
    } else {
      _mm256_storeu_si256(oi, _mm256_maskz_compress_epi64(m, reinterpret_cast<__m256i&>(ints)));
      _mm256_storeu_si256(oa, _mm256_maskz_compress_epi64(m, reinterpret_cast<__m256i&>(a)));
      _mm256_storeu_si256(ob, _mm256_maskz_compress_epi64(m, reinterpret_cast<__m256i&>(b)));
    }
    return __builtin_popcount(k);
  }
#endif
#if GEAL_SPLAT_ISA_LEVEL == 2
  if constexpr (kBytes == 32) {
    const __m256i perm = simd_detail::left_pack_control(sizeof(T) == 4 ? simd_detail::kLeftPack32[k]
                                                                        : simd_detail::kLeftPack64[k]);
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(out_ints),
                        _mm256_permutevar8x32_epi32(reinterpret_cast<__m256i&>(ints), perm));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(out_a), _mm256_permutevar8x32_epi32(reinterpret_cast<__m256i&>(a), perm));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(out_b), _mm256_permutevar8x32_epi32(reinterpret_cast<__m256i&>(b), perm));
    return __builtin_popcount(k);
  }
#endif
#if GEAL_SPLAT_ISA_LEVEL >= 1
  if constexpr (kBytes == 16) {
    int n = 0;
#pragma GCC unroll 4
    for (int i = 0; i < W; ++i) {
      out_ints[n] = I(ints[i]);
      out_a[n] = a[i];
      out_b[n] = b[i];
      n += int((k >> i) & 1);
    }
    return n;
  }
#endif
  int n = 0;
  for (int i = 0; i < W; ++i) {
    if (!((k >> i) & 1)) continue;
    out_ints[n] = I(ints[i]);
    out_a[n] = a[i];
    out_b[n] = b[i];
    ++n;
  }
  return n;
}

}  // namespace GEAL_SPLAT_ISA_NS
}  // namespace cpu
}  // namespace geal_splat
