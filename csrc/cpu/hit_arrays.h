// Hit lists of the blend: (Gaussian, pixel) pairs as parallel arrays, and storage for them. Plain
// data shared by the ISA kernels (cpu/tile_traversal.h) and the portable hit log (cpu/hit_log.h).
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <memory>
#include <type_traits>

namespace geal_splat {
namespace cpu {

// The pixel index of a hit: an integer as wide as T, so that a lane vector of pixels has the
// width of the lane vectors of values it is compacted with.
template <typename T>
using HitIndex = std::conditional_t<sizeof(T) == 4, int32_t, int64_t>;

// Blended (Gaussian, pixel) pairs as parallel arrays: tile-local pixel p = ly * TS + lx, exp(-sigma),
// and T_i, the transmittance in front of the Gaussian.
template <typename T>
struct HitArrays {
  using Index = HitIndex<T>;
  Index* p;
  T* gauss;
  T* trans;
  HitArrays offset(int64_t h) const { return {p + h, gauss + h, trans + h}; }
};

// Owned storage for hit arrays, grown on demand (geometrically; growth keeps the first `keep`
// elements, and new room is left uninitialised: every hit is written before it is read).
template <typename T>
struct HitStorage {
  using Index = HitIndex<T>;
  std::unique_ptr<Index[]> p;
  std::unique_ptr<T[]> gauss, trans;
  int64_t capacity = 0;
  void ensure(int64_t n, int64_t keep = 0) {
    if (capacity >= n) return;
    const int64_t m = std::max<int64_t>(n, 2 * capacity);
    grow(p, m, keep);
    grow(gauss, m, keep);
    grow(trans, m, keep);
    capacity = m;
  }
  HitArrays<T> arrays() { return {p.get(), gauss.get(), trans.get()}; }

 private:
  template <typename U>
  static void grow(std::unique_ptr<U[]>& v, int64_t m, int64_t keep) {
    std::unique_ptr<U[]> w(new U[m]);
    if (keep > 0) std::memcpy(w.get(), v.get(), sizeof(U) * keep);
    v = std::move(w);
  }
};

}  // namespace cpu
}  // namespace geal_splat
