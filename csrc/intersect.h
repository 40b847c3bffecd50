// Tile intersection op: driver declaration.
#pragma once

#include <ATen/ATen.h>

#include <tuple>

namespace geal_splat {

// Bins I images' Gaussians into tiles of tile_size (8, 16 or 32) pixels.
//   means2d   [I, N, 2], conics [I, N, 3], depths [I, N], radii [I, N] int32 (0 = culled):
//             projection outputs with scene and camera dims flattened (image i = s * C + c)
//   opacities [J, N] with I % J == 0; image i uses row i / (I / J) (J = S: shared by cameras)
// A Gaussian enters every tile holding a pixel centre within sqrt(2 ln(255 o)) standard deviations
// per axis (conservative: every pixel where alpha >= 1/255 is covered); o < 1/255 is culled.
// Returns tile_offsets int64 [I, tiles_y, tiles_x] (start of each tile's range; a range ends at the
// next tile's start, the last at M) and flat_ids int32 [M] (Gaussian index n within its image),
// sorted by (image, tile, depth, index). Not differentiable.
std::tuple<at::Tensor, at::Tensor> intersect_tiles(const at::Tensor& means2d, const at::Tensor& conics,
                                                   const at::Tensor& opacities, const at::Tensor& depths,
                                                   const at::Tensor& radii, int64_t width, int64_t height,
                                                   int64_t tile_size);

}  // namespace geal_splat
