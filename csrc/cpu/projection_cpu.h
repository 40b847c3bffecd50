// EWA projection of 3D Gaussians (SPEC §2), forward and backward: torch-free templates on raw
// pointers. The caller passes the parallel loop (a functor `pf(n, grain, fn(begin, end))`), so the
// extension runs these with at::parallel_for and the ctest executable with a plain loop or threads.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>

#include "cpu/constants.h"

namespace geal_splat {
namespace cpu {

// All arrays are dense, row-major. S scenes, C cameras per scene, N Gaussians per scene.
template <typename T>
struct ProjectionArgs {
  int64_t S = 0, C = 0, N = 0;
  const T* means = nullptr;     // [S, N, 3] world-space centres
  const T* quats = nullptr;     // [S, N, 4] (w, x, y, z), any non-zero norm; nullptr when covars given
  const T* scales = nullptr;    // [S, N, 3]; nullptr when covars given
  const T* covars = nullptr;    // [S, N, 3, 3]; used when quats == nullptr
  const T* viewmats = nullptr;  // [S, C, 4, 4] world-to-camera, OpenCV axes
  const T* Ks = nullptr;        // [S, C, 3, 3] pinhole intrinsics
  int64_t width = 0, height = 0;
  T eps2d = T(0.3), near_plane = T(0.01), far_plane = T(1e10);
};

// Unit-normalised quaternion (w, x, y, z) -> rotation matrix R (row-major 3x3).
template <typename T>
inline void quat_to_rotmat(const T* q_raw, T* R, T* q_unit, T* inv_norm) {
  const T n = std::sqrt(q_raw[0] * q_raw[0] + q_raw[1] * q_raw[1] + q_raw[2] * q_raw[2] + q_raw[3] * q_raw[3]);
  const T inv = n > T(0) ? T(1) / n : T(0);
  const T w = q_raw[0] * inv, x = q_raw[1] * inv, y = q_raw[2] * inv, z = q_raw[3] * inv;
  q_unit[0] = w; q_unit[1] = x; q_unit[2] = y; q_unit[3] = z;
  *inv_norm = inv;
  R[0] = 1 - 2 * (y * y + z * z); R[1] = 2 * (x * y - w * z);     R[2] = 2 * (x * z + w * y);
  R[3] = 2 * (x * y + w * z);     R[4] = 1 - 2 * (x * x + z * z); R[5] = 2 * (y * z - w * x);
  R[6] = 2 * (x * z - w * y);     R[7] = 2 * (y * z + w * x);     R[8] = 1 - 2 * (x * x + y * y);
}

// World covariance of Gaussian (s, n): from quats/scales (M = R S, Sigma = M M^T) or copied.
template <typename T>
inline void world_covariance(const ProjectionArgs<T>& a, int64_t sn, T* Sigma, T* Rq, T* M, T* q_unit, T* inv_norm) {
  if (a.quats != nullptr) {
    quat_to_rotmat(a.quats + sn * 4, Rq, q_unit, inv_norm);
    const T* s = a.scales + sn * 3;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) M[i * 3 + j] = Rq[i * 3 + j] * s[j];
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j)
        Sigma[i * 3 + j] = M[i * 3 + 0] * M[j * 3 + 0] + M[i * 3 + 1] * M[j * 3 + 1] + M[i * 3 + 2] * M[j * 3 + 2];
  } else {
    const T* cv = a.covars + sn * 9;
    for (int i = 0; i < 9; ++i) Sigma[i] = cv[i];
  }
}

// Per (camera, Gaussian) intermediate quantities shared by forward and backward.
template <typename T>
struct CameraTerms {
  T Rw[9];   // world-to-camera rotation
  T t[3];    // camera-space centre
  T fx, fy, cx, cy;
  T ux, uy;  // clamped tx/tz, ty/tz
  bool ux_free, uy_free;  // clamp inactive (gradient passes)
  T J[6];    // 2x3 Jacobian
  T Sc[9];   // camera covariance R Sigma R^T
  T cov2[3]; // Sigma2D (a, b, c) incl. eps2d
  T det;
  bool depth_ok, valid;
};

template <typename T>
inline void camera_terms(const ProjectionArgs<T>& a, int64_t s, int64_t c, int64_t n, const T* Sigma, CameraTerms<T>& ct) {
  const T* V = a.viewmats + (s * a.C + c) * 16;
  const T* K = a.Ks + (s * a.C + c) * 9;
  const T* mu = a.means + (s * a.N + n) * 3;
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) ct.Rw[i * 3 + j] = V[i * 4 + j];
    ct.t[i] = V[i * 4 + 0] * mu[0] + V[i * 4 + 1] * mu[1] + V[i * 4 + 2] * mu[2] + V[i * 4 + 3];
  }
  ct.fx = K[0]; ct.fy = K[4]; ct.cx = K[2]; ct.cy = K[5];
  const T tz = ct.t[2];
  ct.depth_ok = tz >= a.near_plane && tz <= a.far_plane;
  ct.valid = false;
  if (!ct.depth_ok) return;
  const T lim_x = T(kFovClamp) * (T(0.5) * T(a.width)) / ct.fx;
  const T lim_y = T(kFovClamp) * (T(0.5) * T(a.height)) / ct.fy;
  const T rx = ct.t[0] / tz, ry = ct.t[1] / tz;
  ct.ux = std::min(std::max(rx, -lim_x), lim_x);
  ct.uy = std::min(std::max(ry, -lim_y), lim_y);
  ct.ux_free = rx >= -lim_x && rx <= lim_x;
  ct.uy_free = ry >= -lim_y && ry <= lim_y;
  ct.J[0] = ct.fx / tz; ct.J[1] = 0; ct.J[2] = -ct.fx * ct.ux / tz;
  ct.J[3] = 0; ct.J[4] = ct.fy / tz; ct.J[5] = -ct.fy * ct.uy / tz;
  // Sc = Rw Sigma Rw^T
  T tmp[9];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      tmp[i * 3 + j] = ct.Rw[i * 3 + 0] * Sigma[0 * 3 + j] + ct.Rw[i * 3 + 1] * Sigma[1 * 3 + j] + ct.Rw[i * 3 + 2] * Sigma[2 * 3 + j];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      ct.Sc[i * 3 + j] = tmp[i * 3 + 0] * ct.Rw[j * 3 + 0] + tmp[i * 3 + 1] * ct.Rw[j * 3 + 1] + tmp[i * 3 + 2] * ct.Rw[j * 3 + 2];
  // cov2 = J Sc J^T (full 2x2), symmetrised off-diagonal.
  T JS[6];
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 3; ++j)
      JS[i * 3 + j] = ct.J[i * 3 + 0] * ct.Sc[0 * 3 + j] + ct.J[i * 3 + 1] * ct.Sc[1 * 3 + j] + ct.J[i * 3 + 2] * ct.Sc[2 * 3 + j];
  const T c00 = JS[0] * ct.J[0] + JS[1] * ct.J[1] + JS[2] * ct.J[2];
  const T c01 = JS[0] * ct.J[3] + JS[1] * ct.J[4] + JS[2] * ct.J[5];
  const T c10 = JS[3] * ct.J[0] + JS[4] * ct.J[1] + JS[5] * ct.J[2];
  const T c11 = JS[3] * ct.J[3] + JS[4] * ct.J[4] + JS[5] * ct.J[5];
  ct.cov2[0] = c00 + a.eps2d;
  ct.cov2[1] = T(0.5) * (c01 + c10);
  ct.cov2[2] = c11 + a.eps2d;
  ct.det = ct.cov2[0] * ct.cov2[2] - ct.cov2[1] * ct.cov2[1];
  ct.valid = ct.det > T(0);
}

// Forward. Outputs: means2d [S,C,N,2], conics [S,C,N,3] (a, b, c of Sigma2D^-1 = [[a,b],[b,c]]),
// depths [S,C,N] (camera tz, also for culled ones), radii [S,C,N] (ceil(3 sqrt(lambda_max)),
// 0 when culled by near/far or det <= 0). Culled Gaussians get zero means2d and conics.
template <typename T, typename ParallelFor>
void projection_forward(const ProjectionArgs<T>& a, T* means2d, T* conics, T* depths, int32_t* radii, ParallelFor&& pf) {
  const int64_t total = a.S * a.C * a.N;
  pf(total, 256, [&](int64_t begin, int64_t end) {
    for (int64_t idx = begin; idx < end; ++idx) {
      const int64_t n = idx % a.N;
      const int64_t c = (idx / a.N) % a.C;
      const int64_t s = idx / (a.N * a.C);
      T Sigma[9], Rq[9], M[9], qu[4], inv;
      world_covariance(a, s * a.N + n, Sigma, Rq, M, qu, &inv);
      CameraTerms<T> ct;
      camera_terms(a, s, c, n, Sigma, ct);
      depths[idx] = ct.t[2];
      if (!ct.valid) {
        means2d[idx * 2 + 0] = 0; means2d[idx * 2 + 1] = 0;
        conics[idx * 3 + 0] = 0; conics[idx * 3 + 1] = 0; conics[idx * 3 + 2] = 0;
        radii[idx] = 0;
        continue;
      }
      const T tz = ct.t[2];
      means2d[idx * 2 + 0] = ct.fx * ct.t[0] / tz + ct.cx;
      means2d[idx * 2 + 1] = ct.fy * ct.t[1] / tz + ct.cy;
      conics[idx * 3 + 0] = ct.cov2[2] / ct.det;
      conics[idx * 3 + 1] = -ct.cov2[1] / ct.det;
      conics[idx * 3 + 2] = ct.cov2[0] / ct.det;
      const T half_trace = T(0.5) * (ct.cov2[0] + ct.cov2[2]);
      const T lam = half_trace + std::sqrt(std::max(half_trace * half_trace - ct.det, T(0)));
      const double r = std::ceil(3.0 * std::sqrt(std::max(double(lam), 0.0)));
      radii[idx] = int32_t(std::min(r, 2147483647.0));
    }
  });
}

// Backward: cotangents of means2d, conics, depths -> gradients of means [S,N,3] and of quats
// [S,N,4] + scales [S,N,3] or covars [S,N,3,3] (whichever the forward used; the other pointers may
// be nullptr). Parallel over (scene, Gaussian): one work item loops over its cameras in order, so
// every output element is written by one thread in a fixed order (race-free, deterministic).
template <typename T, typename ParallelFor>
void projection_backward(const ProjectionArgs<T>& a, const T* v_means2d, const T* v_conics, const T* v_depths,
                         T* v_means, T* v_quats, T* v_scales, T* v_covars, ParallelFor&& pf) {
  const int64_t total = a.S * a.N;
  pf(total, 64, [&](int64_t begin, int64_t end) {
    for (int64_t sn = begin; sn < end; ++sn) {
      const int64_t s = sn / a.N, n = sn % a.N;
      T Sigma[9], Rq[9], M[9], qu[4], inv;
      world_covariance(a, sn, Sigma, Rq, M, qu, &inv);
      T vmu[3] = {0, 0, 0};
      T vSigma[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};
      for (int64_t c = 0; c < a.C; ++c) {
        const int64_t idx = (s * a.C + c) * a.N + n;
        CameraTerms<T> ct;
        camera_terms(a, s, c, n, Sigma, ct);
        T vt[3] = {0, 0, v_depths[idx]};
        if (ct.valid) {
          const T tx = ct.t[0], ty = ct.t[1], tz = ct.t[2];
          const T tz2 = tz * tz;
          const T vmx = v_means2d[idx * 2 + 0], vmy = v_means2d[idx * 2 + 1];
          vt[0] += vmx * ct.fx / tz;
          vt[1] += vmy * ct.fy / tz;
          vt[2] += -vmx * ct.fx * tx / tz2 - vmy * ct.fy * ty / tz2;
          // conic (Q00, Q01, Q11) = (c, -b, a) / det of cov2 = (a, b, c).
          const T ca = ct.cov2[0], cb = ct.cov2[1], cc = ct.cov2[2];
          const T va = v_conics[idx * 3 + 0], vb = v_conics[idx * 3 + 1], vc = v_conics[idx * 3 + 2];
          const T id2 = T(1) / (ct.det * ct.det);
          const T g_a = (-va * cc * cc + vb * cb * cc - vc * cb * cb) * id2;
          const T g_b = (T(2) * va * cb * cc - vb * (ca * cc + cb * cb) + T(2) * vc * ca * cb) * id2;
          const T g_c = (-va * cb * cb + vb * ca * cb - vc * ca * ca) * id2;
          // Symmetric gradient of the full 2x2 cov2 (b = (c01 + c10) / 2).
          const T G[4] = {g_a, T(0.5) * g_b, T(0.5) * g_b, g_c};
          // cov2 = J Sc J^T: vJ = G J (Sc + Sc^T), vSc = J^T G J.
          T GJ[6];
          for (int i = 0; i < 2; ++i)
            for (int j = 0; j < 3; ++j) GJ[i * 3 + j] = G[i * 2 + 0] * ct.J[0 * 3 + j] + G[i * 2 + 1] * ct.J[1 * 3 + j];
          T vJ[6];
          for (int i = 0; i < 2; ++i)
            for (int j = 0; j < 3; ++j) {
              T acc = 0;
              for (int k = 0; k < 3; ++k) acc += GJ[i * 3 + k] * (ct.Sc[k * 3 + j] + ct.Sc[j * 3 + k]);
              vJ[i * 3 + j] = acc;
            }
          T vSc[9];
          for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j) vSc[i * 3 + j] = ct.J[0 * 3 + i] * GJ[0 * 3 + j] + ct.J[1 * 3 + i] * GJ[1 * 3 + j];
          // vSigma += Rw^T vSc Rw
          T tmp[9];
          for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j)
              tmp[i * 3 + j] = ct.Rw[0 * 3 + i] * vSc[0 * 3 + j] + ct.Rw[1 * 3 + i] * vSc[1 * 3 + j] + ct.Rw[2 * 3 + i] * vSc[2 * 3 + j];
          for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j)
              vSigma[i * 3 + j] += tmp[i * 3 + 0] * ct.Rw[0 * 3 + j] + tmp[i * 3 + 1] * ct.Rw[1 * 3 + j] + tmp[i * 3 + 2] * ct.Rw[2 * 3 + j];
          // J entries as functions of t: J00 = fx/tz, J02 = -fx ux / tz (ux = clamp(tx/tz)).
          vt[2] += -vJ[0] * ct.fx / tz2 - vJ[4] * ct.fy / tz2;
          vt[2] += vJ[2] * ct.fx * ct.ux / tz2;
          vt[2] += vJ[5] * ct.fy * ct.uy / tz2;
          if (ct.ux_free) {
            vt[0] += -vJ[2] * ct.fx / tz2;
            vt[2] += vJ[2] * ct.fx * tx / (tz2 * tz);
          }
          if (ct.uy_free) {
            vt[1] += -vJ[5] * ct.fy / tz2;
            vt[2] += vJ[5] * ct.fy * ty / (tz2 * tz);
          }
        }
        for (int j = 0; j < 3; ++j) vmu[j] += ct.Rw[0 * 3 + j] * vt[0] + ct.Rw[1 * 3 + j] * vt[1] + ct.Rw[2 * 3 + j] * vt[2];
      }
      for (int j = 0; j < 3; ++j) v_means[sn * 3 + j] = vmu[j];
      if (a.quats == nullptr) {
        for (int i = 0; i < 9; ++i) v_covars[sn * 9 + i] = vSigma[i];
        continue;
      }
      // Sigma = M M^T -> vM = (vSigma + vSigma^T) M ; M = Rq diag(s).
      T vM[9];
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
          T acc = 0;
          for (int k = 0; k < 3; ++k) acc += (vSigma[i * 3 + k] + vSigma[k * 3 + i]) * M[k * 3 + j];
          vM[i * 3 + j] = acc;
        }
      const T* sc = a.scales + sn * 3;
      T vR[9];
      for (int j = 0; j < 3; ++j) {
        T acc = 0;
        for (int i = 0; i < 3; ++i) {
          vR[i * 3 + j] = vM[i * 3 + j] * sc[j];
          acc += vM[i * 3 + j] * Rq[i * 3 + j];
        }
        v_scales[sn * 3 + j] = acc;
      }
      const T w = qu[0], x = qu[1], y = qu[2], z = qu[3];
      T vq[4];
      vq[0] = 2 * (-z * vR[1] + y * vR[2] + z * vR[3] - x * vR[5] - y * vR[6] + x * vR[7]);
      vq[1] = 2 * (y * vR[1] + z * vR[2] + y * vR[3] - 2 * x * vR[4] - w * vR[5] + z * vR[6] + w * vR[7] - 2 * x * vR[8]);
      vq[2] = 2 * (-2 * y * vR[0] + x * vR[1] + w * vR[2] + x * vR[3] + z * vR[5] - w * vR[6] + z * vR[7] - 2 * y * vR[8]);
      vq[3] = 2 * (-2 * z * vR[0] - w * vR[1] + x * vR[2] + w * vR[3] - 2 * z * vR[4] + y * vR[5] + x * vR[6] + y * vR[7]);
      // Through q_unit = q / |q|: vq_raw = (vq - q_unit (q_unit . vq)) / |q|.
      const T dot = w * vq[0] + x * vq[1] + y * vq[2] + z * vq[3];
      for (int i = 0; i < 4; ++i) v_quats[sn * 4 + i] = (vq[i] - qu[i] * dot) * inv;
    }
  });
}

}  // namespace cpu
}  // namespace geal_splat
