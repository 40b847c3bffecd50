// EWA projection op (SPEC §2): driver declarations.
#pragma once

#include <ATen/ATen.h>
#include <c10/util/Optional.h>

#include <tuple>

namespace geal_splat {

// Projects S scenes of N 3D Gaussians into C cameras each.
//   means    [S, N, 3]   world-space centres
//   quats    [S, N, 4]   (w, x, y, z), normalised inside; with scales, or absent when covars given
//   scales   [S, N, 3]
//   covars   [S, N, 3, 3] world covariances; used instead of quats/scales when given
//   viewmats [S, C, 4, 4] world-to-camera, OpenCV axes
//   Ks       [S, C, 3, 3] pinhole intrinsics
//   width, height: image size (with cx, cy: gsplat's Jacobian clamp, SPEC §2)
//   eps2d: added to Sigma2D's diagonal; near_plane/far_plane: cull tz outside [near, far]
// Returns means2d [S, C, N, 2], conics [S, C, N, 3] (a, b, c of Sigma2D^-1 = [[a, b], [b, c]]),
// depths [S, C, N] (camera tz), radii [S, C, N, 2] int32 (gsplat's per-axis ceil(3.33 sigma),
// 0 = culled or off screen).
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> projection_ewa(
    const at::Tensor& means, const c10::optional<at::Tensor>& quats, const c10::optional<at::Tensor>& scales,
    const c10::optional<at::Tensor>& covars, const at::Tensor& viewmats, const at::Tensor& Ks, int64_t width,
    int64_t height, double eps2d, double near_plane, double far_plane);

// Backward of projection_ewa for cotangents v_means2d [S,C,N,2], v_conics [S,C,N,3],
// v_depths [S,C,N]. Returns v_means [S,N,3], v_quats [S,N,4], v_scales [S,N,3],
// v_covars [S,N,3,3]; the pair not used by the forward (quats/scales or covars) is returned with
// shape [0]. Camera parameters get no gradient.
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> projection_ewa_backward(
    const at::Tensor& means, const c10::optional<at::Tensor>& quats, const c10::optional<at::Tensor>& scales,
    const c10::optional<at::Tensor>& covars, const at::Tensor& viewmats, const at::Tensor& Ks, int64_t width,
    int64_t height, double eps2d, double near_plane, double far_plane, const at::Tensor& v_means2d,
    const at::Tensor& v_conics, const at::Tensor& v_depths);

}  // namespace geal_splat
