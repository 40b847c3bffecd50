// Rasterize-to-pixels op (front-to-back compositing of any number of channels, optionally with a
// depth channel): declarations.
#pragma once

#include <ATen/ATen.h>
#include <c10/util/Optional.h>

#include <tuple>

namespace geal_splat {

// Composites I images of height x width.
//   means2d [I, N, 2], conics [I, N, 3]  projected Gaussians (image i = s * C + c)
//   colors  [Jc, N, D]  optional, any D >= 1; I % Jc == 0, image i uses row i / (I / Jc)
//   opacities [Jo, N]   I % Jo == 0, image i uses row i / (I / Jo)
//   depths  [I, N]      optional: appends a depth channel sum_i z_i alpha_i T_i (background 0),
//                       divided by max(alpha, 1e-10) when expected_depth; colors or depths required
//   backgrounds [I, D]  optional (needs colors), added as T_final * background
//   tile_offsets int64 [I, tiles_y, tiles_x], flat_ids int32 [M]: from intersect_tiles
//   topk: number of largest contributors alpha_i T_i to report per pixel (0: none)
//   keep_hits: keep the hit log (cpu/hit_log.h) for the backward, which then skips its replay;
//              dropped (empty outputs) when it would exceed kHitLogHitsPerThread per thread
// Returns render_colors [I, H, W, D'] (D' = D + 1 with depths, D without), render_alphas
// [I, H, W, 1] (1 - T_final), topk_ids int32 [I, H, W, K] (Gaussian index n, -1 where empty),
// topk_weights [I, H, W, K] (decreasing, ties keep the front-most, 0 where empty; K = topk), and
// the hit log: hit_starts int64 [M + 1], hit_pixels int16 [Hits], hit_values [2, Hits]
// (exp(-sigma), T_i), or [0], [0], [2, 0] when none is kept.
using RasterizeOutputs = std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>;
RasterizeOutputs rasterize_to_pixels(const at::Tensor& means2d, const at::Tensor& conics,
                                     const c10::optional<at::Tensor>& colors, const at::Tensor& opacities,
                                     const c10::optional<at::Tensor>& depths,
                                     const c10::optional<at::Tensor>& backgrounds, const at::Tensor& tile_offsets,
                                     const at::Tensor& flat_ids, int64_t width, int64_t height, int64_t tile_size,
                                     int64_t topk, bool expected_depth, bool keep_hits);

// Backward for cotangents v_render_colors [I, H, W, D'] and v_render_alphas [I, H, W, 1], with the
// forward's hit log when it kept one (checked against the tile lists), else by replaying the blend.
// Returns v_means2d [I,N,2], v_conics [I,N,3], v_colors [Jc,N,D] ([0] without colors),
// v_opacities [Jo,N], v_depths [I,N] ([0] without depths), v_backgrounds [I,D] ([0] without) and,
// with absgrad, v_means2d_abs [I,N,2]: per Gaussian and component the sum over its pixels of
// |that pixel's term of v_means2d| (gsplat's absgrad; [0] without, and not computed).
using RasterizeBackwardOutputs =
    std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>;
RasterizeBackwardOutputs rasterize_to_pixels_backward(
    const at::Tensor& means2d, const at::Tensor& conics, const c10::optional<at::Tensor>& colors,
    const at::Tensor& opacities, const c10::optional<at::Tensor>& depths, const c10::optional<at::Tensor>& backgrounds,
    const at::Tensor& tile_offsets, const at::Tensor& flat_ids, int64_t width, int64_t height, int64_t tile_size,
    bool expected_depth, const at::Tensor& v_render_colors, const at::Tensor& v_render_alphas,
    const c10::optional<at::Tensor>& hit_starts, const c10::optional<at::Tensor>& hit_pixels,
    const c10::optional<at::Tensor>& hit_values, bool absgrad);

}  // namespace geal_splat
