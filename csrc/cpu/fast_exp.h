// exp(x) on SIMD lanes (lanes.h), so that the blend's one exp per (Gaussian, pixel) pair runs W at
// a time. std::exp is a scalar library call that compilers vectorise only under -ffast-math, which
// we do not use (it would also relax the NaN and rounding rules the kernels rely on).
//
// Method: Cody-Waite range reduction x = n ln2 + r with |r| <= ln2 / 2, the Taylor series of
// exp(r) to degree 7 (float) or 13 (double), whose truncation errors are below 1e-8 and 5e-18
// relative, and 2^n assembled in the exponent bits. tests/cpp checks it against std::exp (within
// 2 ulp over the blend's range and beyond).
//
// Every input is defined: x is clamped to the range where 2^n is a normal number, so exp of
// anything below about -87 (float) / -708 (double) returns a tiny positive number instead of 0, and
// NaN maps to the lower clamp. The blend only uses exp(-sigma) for sigma in [0, ln(255 o)], where
// the clamp is never reached.
#pragma once

#include <cstdint>

#include "cpu/lanes.h"

namespace geal_splat {
namespace cpu {
inline namespace GEAL_SPLAT_ISA_NS {

template <typename T>
struct FastExpTraits;

template <>
struct FastExpTraits<float> {
  static constexpr int kMantissaBits = 23;
  static constexpr int kExponentBias = 127;
  static constexpr float kMin = -87.0f, kMax = 88.0f;
  static constexpr float kLn2Hi = 0.693359375f;  // few mantissa bits: n * kLn2Hi is exact
  static constexpr float kLn2Lo = -2.12194440e-4f;
  static constexpr int kDegree = 7;
};

template <>
struct FastExpTraits<double> {
  static constexpr int kMantissaBits = 52;
  static constexpr int kExponentBias = 1023;
  static constexpr double kMin = -708.0, kMax = 709.0;
  static constexpr double kLn2Hi = 6.93147180369123816490e-01;
  static constexpr double kLn2Lo = 1.90821492927058770002e-10;
  static constexpr int kDegree = 13;
};

// 1 / k! for k = 0 .. 13, the Taylor coefficients of exp.
constexpr double kInvFactorial[14] = {1.0,
                                      1.0,
                                      1.0 / 2,
                                      1.0 / 6,
                                      1.0 / 24,
                                      1.0 / 120,
                                      1.0 / 720,
                                      1.0 / 5040,
                                      1.0 / 40320,
                                      1.0 / 362880,
                                      1.0 / 3628800,
                                      1.0 / 39916800,
                                      1.0 / 479001600,
                                      1.0 / 6227020800.0};

template <typename T, int W>
inline typename Lanes<T, W>::V fast_exp(typename Lanes<T, W>::V x) {
  using L = Lanes<T, W>;
  using Tr = FastExpTraits<T>;
  using V = typename L::V;
  using M = typename L::M;
  // Clamp written so that NaN compares false and lands on kMin.
  x = x > T(Tr::kMin) ? x : L::broadcast(T(Tr::kMin));
  x = x < T(Tr::kMax) ? x : L::broadcast(T(Tr::kMax));
  // n = round(x / ln2) by the shifter trick: adding 1.5 * 2^mantissa drops the fraction bits in the
  // default round-to-nearest mode. |x / ln2| < 1100 is far inside the trick's range.
  // The integer n is the difference of the shifted sum's bits and the shifter's (both share one
  // exponent): integer lanes, where a float-to-int conversion of doubles has no instruction before
  // AVX-512DQ.
  const T shifter = T(1.5) * T(typename L::I(1) << Tr::kMantissaBits);
  const V shifted = x * T(1.4426950408889634) + shifter;
  const V n = shifted - shifter;
  const V r = (x - n * T(Tr::kLn2Hi)) - n * T(Tr::kLn2Lo);
  V p = L::broadcast(T(kInvFactorial[Tr::kDegree]));
  for (int k = Tr::kDegree - 1; k >= 0; --k) p = p * r + T(kInvFactorial[k]);
  const M ni = L::value_to_bits(shifted) - L::value_to_bits(L::broadcast(shifter));
  const M e = (ni + Tr::kExponentBias) << Tr::kMantissaBits;
  return p * L::bits_to_value(e);
}

}  // namespace GEAL_SPLAT_ISA_NS
}  // namespace cpu
}  // namespace geal_splat
