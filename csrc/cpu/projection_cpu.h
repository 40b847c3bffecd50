// EWA projection of 3D Gaussians (SPEC §2), forward and backward: torch-free templates on raw
// pointers. The caller passes the parallel loop (a functor `pf(n, grain, fn(begin, end))`), so the
// extension runs these with at::parallel_for and the ctest executable with a plain loop or threads.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <type_traits>

#include "cpu/constants.h"
#include "cpu/lanes.h"
#include "cpu/projection_args.h"
#include "cpu/simd_target.h"

namespace geal_splat {
namespace cpu {
inline namespace GEAL_SPLAT_ISA_NS {


// Forward and backward run on lanes of Gaussians: one vector register of T (GCC vector extension,
// the widest that -march allows) per quantity, each work item W Gaussians of one scene. The
// operations and their order are those of the per-Gaussian scalar code they replaced (without FMA
// contraction the results are the same bits; with it, GCC may fuse differently in vector and
// scalar code, a difference of float rounding). Culled lanes are computed too and dropped by
// selects. Square root through intrinsics: GCC keeps std::sqrt scalar (a libm call sets errno for
// negative arguments), and vector-extension types have no sqrt.
//
// The width follows the ISA level of the unit that compiles this header (simd_target.h): each kernel
// unit (cpu/raster_kernels_*.cpp) instantiates the projection for its level, and the op driver calls
// the one of the path in use (isa_dispatch.h), like the compositing kernels.
#if GEAL_SPLAT_ISA_LEVEL == 3
constexpr int kProjBytes = 64;
#elif GEAL_SPLAT_ISA_LEVEL == 2
constexpr int kProjBytes = 32;
#else
constexpr int kProjBytes = 16;
#endif

// The lane vectors of lanes.h at that width (V, M for comparison results, load, store), plus the
// square root, max and min the projection needs.
template <typename T>
struct ProjLanes : Lanes<T, kProjBytes / int(sizeof(T))> {
  static constexpr int W = kProjBytes / int(sizeof(T));
  using V = typename Lanes<T, W>::V;
  using M = typename Lanes<T, W>::M;
  using I = typename Lanes<T, W>::I;

  static V sqrt(V x) {
#if GEAL_SPLAT_ISA_LEVEL == 3
    // The masked forms with every lane set: the unmasked ones pass an undefined vector that trips
    // GCC 12's -Wmaybe-uninitialized.
    if constexpr (kProjBytes == 64 && sizeof(T) == 4) {
      return from(_mm512_mask_sqrt_ps(to<__m512>(x), 0xffff, to<__m512>(x)));
    }
    if constexpr (kProjBytes == 64 && sizeof(T) == 8) return from(_mm512_mask_sqrt_pd(to<__m512d>(x), 0xff, to<__m512d>(x)));
#elif GEAL_SPLAT_ISA_LEVEL == 2
    if constexpr (kProjBytes == 32 && sizeof(T) == 4) return from(_mm256_sqrt_ps(to<__m256>(x)));
    if constexpr (kProjBytes == 32 && sizeof(T) == 8) return from(_mm256_sqrt_pd(to<__m256d>(x)));
#elif GEAL_SPLAT_ISA_LEVEL == 1
    if constexpr (kProjBytes == 16 && sizeof(T) == 4) return from(_mm_sqrt_ps(to<__m128>(x)));
    if constexpr (kProjBytes == 16 && sizeof(T) == 8) return from(_mm_sqrt_pd(to<__m128d>(x)));
#endif
    for (int j = 0; j < W; ++j) x[j] = std::sqrt(x[j]);
    return x;
  }
  // std::max(a, b) and std::min(a, b) lane by lane: (a < b) ? b : a and (b < a) ? b : a.
  static V max(V a, V b) { return a < b ? b : a; }
  static V min(V a, V b) { return b < a ? b : a; }
  template <typename N>
  static N to(V x) {
    N n;
    std::memcpy(&n, &x, sizeof(n));
    return n;
  }
  template <typename N>
  static V from(N n) {
    V x;
    std::memcpy(&x, &n, sizeof(x));
    return x;
  }
};

// World covariances of the Gaussians [sn, sn + count) of one scene as lanes (count <= W; the
// lanes past count repeat the first Gaussian): Sigma = M M^T with M = R diag(scales), R from the
// unit-normalised quaternion (w, x, y, z) (row-major 3x3), or the given covariance. Sigma is
// symmetric bit for bit (the same products summed in the same order), so its lower half is copied.
// With quats, also R, M, the unit quaternion and 1 / |q|, for the backward.
template <typename T>
struct WorldLanes {
  using V = typename ProjLanes<T>::V;
  V Sigma[9], R[9], M[9], q[4], inv, scale[3];
};

template <typename T>
inline void world_covariance_lanes(const ProjectionArgs<T>& a, int64_t sn, int64_t count, WorldLanes<T>& w) {
  using L = ProjLanes<T>;
  using V = typename L::V;
  constexpr int W = L::W;
  alignas(64) T col[9][W];
  if (a.quats != nullptr) {
    for (int j = 0; j < W; ++j) {
      const int64_t g = sn + (j < count ? j : 0);
      for (int k = 0; k < 4; ++k) col[k][j] = a.quats[g * 4 + k];
      for (int k = 0; k < 3; ++k) col[4 + k][j] = a.scales[g * 3 + k];
    }
    const V q0 = L::load(col[0]), q1 = L::load(col[1]), q2 = L::load(col[2]), q3 = L::load(col[3]);
    const V n = L::sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3);
    w.inv = n > T(0) ? T(1) / n : V{};
    const V qw = q0 * w.inv, x = q1 * w.inv, y = q2 * w.inv, z = q3 * w.inv;
    w.q[0] = qw; w.q[1] = x; w.q[2] = y; w.q[3] = z;
    V* R = w.R;
    R[0] = 1 - 2 * (y * y + z * z); R[1] = 2 * (x * y - qw * z);    R[2] = 2 * (x * z + qw * y);
    R[3] = 2 * (x * y + qw * z);    R[4] = 1 - 2 * (x * x + z * z); R[5] = 2 * (y * z - qw * x);
    R[6] = 2 * (x * z - qw * y);    R[7] = 2 * (y * z + qw * x);    R[8] = 1 - 2 * (x * x + y * y);
    for (int k = 0; k < 3; ++k) w.scale[k] = L::load(col[4 + k]);
    for (int i = 0; i < 3; ++i)
      for (int k = 0; k < 3; ++k) w.M[i * 3 + k] = R[i * 3 + k] * w.scale[k];
    const V* M = w.M;
    for (int i = 0; i < 3; ++i)
      for (int k = i; k < 3; ++k)
        w.Sigma[i * 3 + k] = w.Sigma[k * 3 + i] =
            M[i * 3 + 0] * M[k * 3 + 0] + M[i * 3 + 1] * M[k * 3 + 1] + M[i * 3 + 2] * M[k * 3 + 2];
  } else {
    for (int j = 0; j < W; ++j) {
      const int64_t g = sn + (j < count ? j : 0);
      for (int k = 0; k < 9; ++k) col[k][j] = a.covars[g * 9 + k];
    }
    for (int k = 0; k < 9; ++k) w.Sigma[k] = L::load(col[k]);
  }
}

// Per (camera, Gaussian) quantities shared by forward and backward, for camera (s, c) on lanes of
// Gaussians with centres mu and world covariances Sigma: camera-space centre t = Rw mu + tvec,
// ux, uy = tx/tz, ty/tz clamped (ux_free: the clamp is inactive and passes gradients), the EWA
// Jacobian J = [[J0, 0, J2], [0, J4, J5]] (the products with its zeros are left out: they add
// exact zeros), camera covariance Sc = Rw Sigma Rw^T, Sigma2D = J Sc J^T + eps2d I as (ca, cb, cc)
// with the off-diagonal symmetrised, its determinant, the conic (qa, qb, qc) = (cc, -cb, ca) / det
// and the 2D mean (m2x, m2y); valid: near <= tz <= far, det > 0, and det, the conic and the 2D mean
// finite in T. The last condition culls pairs whose 2D footprint overflows the working precision
// (float32: eps2d ~ 1e30, a focal length ~ 1e13, ...): their conic would be 0 or Inf and their
// gradients Inf - Inf; culled pairs render nothing and pass only the depth cotangent (finite).
template <typename T>
struct CameraLanes {
  using V = typename ProjLanes<T>::V;
  using M = typename ProjLanes<T>::M;
  T Rw[9], fx, fy, cx, cy;
  V t[3], ux, uy, J0, J2, J4, J5, Sc[9], ca, cb, cc, det, qa, qb, qc, m2x, m2y;
  M ux_free, uy_free, valid;
};

// x is neither NaN nor +-Inf, lane by lane (NaN fails both comparisons).
template <typename T>
inline typename ProjLanes<T>::M finite_lanes(typename ProjLanes<T>::V x) {
  constexpr T big = std::numeric_limits<T>::max();
  return (x <= big) & (x >= -big);
}

template <typename T>
inline void camera_lanes(const ProjectionArgs<T>& a, int64_t s, int64_t c, const typename ProjLanes<T>::V mu[3],
                         const typename ProjLanes<T>::V Sigma[9], CameraLanes<T>& ct) {
  using L = ProjLanes<T>;
  using V = typename L::V;
  const T* Vm = a.viewmats + (s * a.C + c) * 16;
  const T* K = a.Ks + (s * a.C + c) * 9;
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) ct.Rw[i * 3 + j] = Vm[i * 4 + j];
    ct.t[i] = Vm[i * 4 + 0] * mu[0] + Vm[i * 4 + 1] * mu[1] + Vm[i * 4 + 2] * mu[2] + Vm[i * 4 + 3];
  }
  ct.fx = K[0]; ct.fy = K[4]; ct.cx = K[2]; ct.cy = K[5];
  const V tz = ct.t[2];
  // gsplat's clamp: [-(cx/fx + 0.3 tan), (W - cx)/fx + 0.3 tan], tan = W / (2 fx) (likewise y).
  const T tan_x = (T(0.5) * T(a.width)) / ct.fx, tan_y = (T(0.5) * T(a.height)) / ct.fy;
  const T lo_x = -(ct.cx / ct.fx + T(kFovMargin) * tan_x), hi_x = (T(a.width) - ct.cx) / ct.fx + T(kFovMargin) * tan_x;
  const T lo_y = -(ct.cy / ct.fy + T(kFovMargin) * tan_y), hi_y = (T(a.height) - ct.cy) / ct.fy + T(kFovMargin) * tan_y;
  const V rx = ct.t[0] / tz, ry = ct.t[1] / tz;
  ct.ux = L::min(L::max(rx, V{} + lo_x), V{} + hi_x);
  ct.uy = L::min(L::max(ry, V{} + lo_y), V{} + hi_y);
  ct.ux_free = (rx >= lo_x) & (rx <= hi_x);
  ct.uy_free = (ry >= lo_y) & (ry <= hi_y);
  ct.J0 = ct.fx / tz; ct.J2 = -ct.fx * ct.ux / tz;
  ct.J4 = ct.fy / tz; ct.J5 = -ct.fy * ct.uy / tz;
  const T* Rw = ct.Rw;
  V tmp[9];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      tmp[i * 3 + j] = Rw[i * 3 + 0] * Sigma[0 * 3 + j] + Rw[i * 3 + 1] * Sigma[1 * 3 + j] + Rw[i * 3 + 2] * Sigma[2 * 3 + j];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      ct.Sc[i * 3 + j] = tmp[i * 3 + 0] * Rw[j * 3 + 0] + tmp[i * 3 + 1] * Rw[j * 3 + 1] + tmp[i * 3 + 2] * Rw[j * 3 + 2];
  V JS[6];
  for (int j = 0; j < 3; ++j) {
    JS[j] = ct.J0 * ct.Sc[0 * 3 + j] + ct.J2 * ct.Sc[2 * 3 + j];
    JS[3 + j] = ct.J4 * ct.Sc[1 * 3 + j] + ct.J5 * ct.Sc[2 * 3 + j];
  }
  const V c00 = JS[0] * ct.J0 + JS[2] * ct.J2, c01 = JS[1] * ct.J4 + JS[2] * ct.J5;
  const V c10 = JS[3] * ct.J0 + JS[5] * ct.J2, c11 = JS[4] * ct.J4 + JS[5] * ct.J5;
  ct.ca = c00 + a.eps2d;
  ct.cb = T(0.5) * (c01 + c10);
  ct.cc = c11 + a.eps2d;
  ct.det = ct.ca * ct.cc - ct.cb * ct.cb;
  ct.qa = ct.cc / ct.det; ct.qb = -ct.cb / ct.det; ct.qc = ct.ca / ct.det;
  ct.m2x = ct.fx * ct.t[0] / tz + ct.cx;
  ct.m2y = ct.fy * ct.t[1] / tz + ct.cy;
  ct.valid = (tz >= a.near_plane) & (tz <= a.far_plane) & (ct.det > T(0)) & finite_lanes<T>(ct.det) &
             finite_lanes<T>(ct.qa) & finite_lanes<T>(ct.qb) & finite_lanes<T>(ct.qc) & finite_lanes<T>(ct.m2x) &
             finite_lanes<T>(ct.m2y);
}

// The centres of Gaussians [sn, sn + count) as lanes (the lanes past count repeat the first).
template <typename T>
inline void centre_lanes(const ProjectionArgs<T>& a, int64_t sn, int64_t count, typename ProjLanes<T>::V mu[3]) {
  constexpr int W = ProjLanes<T>::W;
  alignas(64) T col[3][W];
  for (int j = 0; j < W; ++j)
    for (int k = 0; k < 3; ++k) col[k][j] = a.means[(sn + (j < count ? j : 0)) * 3 + k];
  for (int k = 0; k < 3; ++k) mu[k] = ProjLanes<T>::load(col[k]);
}

// A projection of fewer (camera, Gaussian) pairs than this runs inline, as one chunk. The forward
// costs about 30 ns a pair on one core with one camera (less with many: the world covariance is
// shared), the backward about twice that, so this is about a millisecond of forward work. A
// parallel region gains a fraction of that on an idle core but waits a whole scheduler slice for
// its second thread whenever another process holds that core: scene (b) of issue 9 (2048 pairs)
// took 7-12 ms in each projection pass on 2 threads with one core busy, against 0.07 ms inline.
// Every output of a work item depends on that item alone, so the grain never changes a bit.
constexpr int64_t kProjectionSerialPairs = int64_t(1) << 15;

// The parallel work items of both passes: every block of W Gaussians [n0, n0 + count) of every
// scene s, with the block's world covariances and centres on lanes; f(s, n0, count, w, mu).
// `gaussians_per_chunk` sets the parallel grain of a projection of at least `serial_pairs` pairs;
// smaller ones run inline (a single chunk: no parallel region at all).
template <typename T, typename ParallelFor, typename F>
void for_each_gaussian_block(const ProjectionArgs<T>& a, int64_t gaussians_per_chunk, int64_t serial_pairs,
                             ParallelFor&& pf, F&& f) {
  constexpr int W = ProjLanes<T>::W;
  const int64_t blocks = (a.N + W - 1) / W, items = a.S * blocks;
  const int64_t pairs = a.S * a.N * std::max<int64_t>(a.C, 1);
  const int64_t grain = pairs < serial_pairs ? std::max<int64_t>(items, 1) : std::max<int64_t>(1, gaussians_per_chunk / W);
  pf(items, grain, [&](int64_t begin, int64_t end) {
    for (int64_t item = begin; item < end; ++item) {
      const int64_t s = item / blocks, n0 = (item % blocks) * W, count = std::min<int64_t>(W, a.N - n0);
      WorldLanes<T> w;
      world_covariance_lanes(a, s * a.N + n0, count, w);
      typename ProjLanes<T>::V mu[3];
      centre_lanes(a, s * a.N + n0, count, mu);
      f(s, n0, count, w, mu);
    }
  });
}

// Forward. Outputs: means2d [S,C,N,2], conics [S,C,N,3] (a, b, c of Sigma2D^-1 = [[a,b],[b,c]]),
// depths [S,C,N] (camera tz, also for culled ones), radii [S,C,N,2] (gsplat's per-axis
// ceil(3.33 sqrt(Sigma2D_xx)), ceil(3.33 sqrt(Sigma2D_yy)); both 0 when culled by near/far,
// det <= 0 or off screen). Culled Gaussians (not off-screen ones) get zero means2d and conics.
// Work items: W Gaussians of one scene through all its cameras (the world covariance once).
template <typename T, typename ParallelFor>
void projection_forward(const ProjectionArgs<T>& a, T* means2d, T* conics, T* depths, int32_t* radii, ParallelFor&& pf) {
  using L = ProjLanes<T>;
  using V = typename L::V;
  for_each_gaussian_block(a, 256, kProjectionSerialPairs, pf, [&](int64_t s, int64_t n0, int64_t count, const WorldLanes<T>& w,
                                          const V* mu) {
    for (int64_t c = 0; c < a.C; ++c) {
      CameraLanes<T> ct;
      camera_lanes(a, s, c, mu, w.Sigma, ct);
      const V tz = ct.t[2], zero = {};
      const V m2x = ct.valid ? ct.m2x : zero, m2y = ct.valid ? ct.m2y : zero;
      const V qa = ct.valid ? ct.qa : zero, qb = ct.valid ? ct.qb : zero, qc = ct.valid ? ct.qc : zero;
      // Scatter to [S, C, N, ...]; the radii in double, one Gaussian at a time.
      const int64_t idx0 = (s * a.C + c) * a.N + n0;
      for (int j = 0; j < count; ++j) {
        const int64_t idx = idx0 + j;
        depths[idx] = tz[j];
        means2d[idx * 2 + 0] = m2x[j]; means2d[idx * 2 + 1] = m2y[j];
        conics[idx * 3 + 0] = qa[j]; conics[idx * 3 + 1] = qb[j]; conics[idx * 3 + 2] = qc[j];
        // gsplat's radii: per axis, ceil(3.33 sqrt(Sigma2D diagonal)); r < 2^31 is false for NaN
        // too (converting NaN or >= 2^31 to int32 is undefined).
        const double rx = std::ceil(kRadiusSigmas * std::sqrt(std::max(double(ct.ca[j]), 0.0)));
        const double ry = std::ceil(kRadiusSigmas * std::sqrt(std::max(double(ct.cc[j]), 0.0)));
        const int32_t ix = rx < 2147483647.0 ? int32_t(rx) : int32_t(2147483647);
        const int32_t iy = ry < 2147483647.0 ? int32_t(ry) : int32_t(2147483647);
        // Off screen (the box mean2d +- radii misses the image) counts as culled, as in gsplat: no
        // pixel centre there gets alpha >= 1/255 when o <= 1 (3.33 > sqrt(2 ln 255)).
        const double mx = double(m2x[j]), my = double(m2y[j]);
        const bool inside = mx + ix > 0.0 && mx - ix < double(a.width) && my + iy > 0.0 && my - iy < double(a.height);
        const bool keep = ct.valid[j] && inside;
        radii[idx * 2 + 0] = keep ? ix : 0;
        radii[idx * 2 + 1] = keep ? iy : 0;
      }
    }
  });
}

// Backward: cotangents of means2d, conics, depths -> gradients of means [S,N,3] and of quats
// [S,N,4] + scales [S,N,3] or covars [S,N,3,3] (whichever the forward used; the other pointers may
// be nullptr). Work items: W Gaussians of one scene, looping over its cameras in order, so every
// output element is written by one thread in a fixed order (race-free, deterministic). Culled
// (camera, Gaussian) pairs pass only the depth cotangent; their other terms are computed on the
// lanes and dropped by selects.
template <typename T, typename ParallelFor>
void projection_backward(const ProjectionArgs<T>& a, const T* v_means2d, const T* v_conics, const T* v_depths,
                         T* v_means, T* v_quats, T* v_scales, T* v_covars, ParallelFor&& pf) {
  using L = ProjLanes<T>;
  using V = typename L::V;
  constexpr int W = L::W;
  for_each_gaussian_block(a, 64, kProjectionSerialPairs / 2, pf, [&](int64_t s, int64_t n0, int64_t count, const WorldLanes<T>& w,
                                         const V* mu) {
    const int64_t sn0 = s * a.N + n0;
    V vmu[3] = {}, vSigma[9] = {};
    for (int64_t c = 0; c < a.C; ++c) {
      CameraLanes<T> ct;
      camera_lanes(a, s, c, mu, w.Sigma, ct);
      // Cotangents as columns (zero past count).
      alignas(64) T col[6][W] = {};
      const int64_t idx0 = (s * a.C + c) * a.N + n0;
      for (int j = 0; j < count; ++j) {
        const int64_t idx = idx0 + j;
        col[0][j] = v_means2d[idx * 2 + 0]; col[1][j] = v_means2d[idx * 2 + 1];
        for (int k = 0; k < 3; ++k) col[2 + k][j] = v_conics[idx * 3 + k];
        col[5][j] = v_depths[idx];
      }
      const V vmx = L::load(col[0]), vmy = L::load(col[1]), va = L::load(col[2]), vb = L::load(col[3]);
      const V vc = L::load(col[4]), vdep = L::load(col[5]);
      const V tx = ct.t[0], ty = ct.t[1], tz = ct.t[2];
      const V tz2 = tz * tz;
      const T fx = ct.fx, fy = ct.fy;
      V vt0 = vmx * fx / tz, vt1 = vmy * fy / tz;
      V vt2 = vdep + (-vmx * fx * tx / tz2 - vmy * fy * ty / tz2);
      // conic Q = [[qa, qb], [qb, qc]] = cov2^-1: the gradient of the full 2x2 cov2 is
      // G = -Q vQ Q with vQ = [[va, vb/2], [vb/2, vc]] (qb is both off-diagonal entries), symmetric
      // (b = (c01 + c10) / 2). Evaluated as -Q (vQ Q) from the conic itself, not with 1 / det^2:
      // that overflows float32 for small footprints (det ~ 1e-27 with eps2d = 0 and tiny scales) and
      // turned a zero cotangent into 0 * Inf = NaN; vQ Q stays of the order of 1 (a pixel that sees the
      // Gaussian has d^2 ~ 1 / Q), so G is of the order of Q, finite whenever the conic is.
      const V qa = ct.qa, qb = ct.qb, qc = ct.qc, hb = T(0.5) * vb;
      const V P00 = va * qa + hb * qb, P01 = va * qb + hb * qc, P10 = hb * qa + vc * qb, P11 = hb * qb + vc * qc;
      const V g01 = -(qa * P01 + qb * P11), g10 = -(qb * P00 + qc * P10);
      const V g_off = T(0.5) * (g01 + g10);
      const V G[4] = {-(qa * P00 + qb * P10), g_off, g_off, -(qb * P01 + qc * P11)};
      // cov2 = J Sc J^T: vJ = G J (Sc + Sc^T), vSc = J^T G J.
      const V GJ[6] = {G[0] * ct.J0, G[1] * ct.J4, G[0] * ct.J2 + G[1] * ct.J5,
                       G[2] * ct.J0, G[3] * ct.J4, G[2] * ct.J2 + G[3] * ct.J5};
      V vJ[6];
      for (int i = 0; i < 2; ++i)
        for (int j = 0; j < 3; ++j) {
          V acc = GJ[i * 3 + 0] * (ct.Sc[0 * 3 + j] + ct.Sc[j * 3 + 0]);
          for (int k = 1; k < 3; ++k) acc += GJ[i * 3 + k] * (ct.Sc[k * 3 + j] + ct.Sc[j * 3 + k]);
          vJ[i * 3 + j] = acc;
        }
      V vSc[9];
      for (int j = 0; j < 3; ++j) {
        vSc[0 * 3 + j] = ct.J0 * GJ[0 * 3 + j];
        vSc[1 * 3 + j] = ct.J4 * GJ[1 * 3 + j];
        vSc[2 * 3 + j] = ct.J2 * GJ[0 * 3 + j] + ct.J5 * GJ[1 * 3 + j];
      }
      // vSigma += Rw^T vSc Rw
      const T* Rw = ct.Rw;
      V tmp[9];
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
          tmp[i * 3 + j] = Rw[0 * 3 + i] * vSc[0 * 3 + j] + Rw[1 * 3 + i] * vSc[1 * 3 + j] + Rw[2 * 3 + i] * vSc[2 * 3 + j];
      const V zero = {};
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
          vSigma[i * 3 + j] += ct.valid ? tmp[i * 3 + 0] * Rw[0 * 3 + j] + tmp[i * 3 + 1] * Rw[1 * 3 + j] +
                                              tmp[i * 3 + 2] * Rw[2 * 3 + j]
                                        : zero;
      // J entries as functions of t: J00 = fx/tz, J02 = -fx ux / tz (ux = clamp(tx/tz)).
      vt2 += -vJ[0] * fx / tz2 - vJ[4] * fy / tz2;
      vt2 += vJ[2] * fx * ct.ux / tz2;
      vt2 += vJ[5] * fy * ct.uy / tz2;
      vt0 = ct.ux_free ? vt0 + -vJ[2] * fx / tz2 : vt0;
      vt2 = ct.ux_free ? vt2 + vJ[2] * fx * tx / (tz2 * tz) : vt2;
      vt1 = ct.uy_free ? vt1 + -vJ[5] * fy / tz2 : vt1;
      vt2 = ct.uy_free ? vt2 + vJ[5] * fy * ty / (tz2 * tz) : vt2;
      vt0 = ct.valid ? vt0 : zero;
      vt1 = ct.valid ? vt1 : zero;
      vt2 = ct.valid ? vt2 : vdep;
      for (int j = 0; j < 3; ++j) vmu[j] += Rw[0 * 3 + j] * vt0 + Rw[1 * 3 + j] * vt1 + Rw[2 * 3 + j] * vt2;
    }
    // Outputs as columns, scattered below.
    alignas(64) T out[9][W];
    for (int k = 0; k < 3; ++k) L::store(out[k], vmu[k]);
    for (int j = 0; j < count; ++j)
      for (int k = 0; k < 3; ++k) v_means[(sn0 + j) * 3 + k] = out[k][j];
    if (a.quats == nullptr) {
      for (int k = 0; k < 9; ++k) L::store(out[k], vSigma[k]);
      for (int j = 0; j < count; ++j)
        for (int k = 0; k < 9; ++k) v_covars[(sn0 + j) * 9 + k] = out[k][j];
      return;  // this block is done (covariances given: no quats or scales)
    }
    // Sigma = M M^T -> vM = (vSigma + vSigma^T) M ; M = Rq diag(s).
    V vM[9];
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) {
        V acc = (vSigma[i * 3 + 0] + vSigma[0 * 3 + i]) * w.M[0 * 3 + j];
        for (int k = 1; k < 3; ++k) acc += (vSigma[i * 3 + k] + vSigma[k * 3 + i]) * w.M[k * 3 + j];
        vM[i * 3 + j] = acc;
      }
    V vR[9], vs[3];
    for (int j = 0; j < 3; ++j) {
      V acc = vM[0 * 3 + j] * w.R[0 * 3 + j];
      for (int i = 0; i < 3; ++i) {
        vR[i * 3 + j] = vM[i * 3 + j] * w.scale[j];
        if (i > 0) acc += vM[i * 3 + j] * w.R[i * 3 + j];
      }
      vs[j] = acc;
    }
    const V qw = w.q[0], x = w.q[1], y = w.q[2], z = w.q[3];
    V vq[4];
    vq[0] = 2 * (-z * vR[1] + y * vR[2] + z * vR[3] - x * vR[5] - y * vR[6] + x * vR[7]);
    vq[1] = 2 * (y * vR[1] + z * vR[2] + y * vR[3] - 2 * x * vR[4] - qw * vR[5] + z * vR[6] + qw * vR[7] - 2 * x * vR[8]);
    vq[2] = 2 * (-2 * y * vR[0] + x * vR[1] + qw * vR[2] + x * vR[3] + z * vR[5] - qw * vR[6] + z * vR[7] - 2 * y * vR[8]);
    vq[3] = 2 * (-2 * z * vR[0] - qw * vR[1] + x * vR[2] + qw * vR[3] - 2 * z * vR[4] + y * vR[5] + x * vR[6] + y * vR[7]);
    // Through q_unit = q / |q|: vq_raw = (vq - q_unit (q_unit . vq)) / |q|.
    const V dot = qw * vq[0] + x * vq[1] + y * vq[2] + z * vq[3];
    for (int k = 0; k < 3; ++k) L::store(out[k], vs[k]);
    for (int k = 0; k < 4; ++k) L::store(out[3 + k], (vq[k] - w.q[k] * dot) * w.inv);
    for (int j = 0; j < count; ++j) {
      for (int k = 0; k < 3; ++k) v_scales[(sn0 + j) * 3 + k] = out[k][j];
      for (int k = 0; k < 4; ++k) v_quats[(sn0 + j) * 4 + k] = out[3 + k][j];
    }
  });
}

}  // namespace GEAL_SPLAT_ISA_NS
}  // namespace cpu
}  // namespace geal_splat
