// Inputs of the compositing kernels (forward and backward), as raw pointers with their shapes.
#pragma once

#include <algorithm>
#include <cstdint>

namespace geal_splat {
namespace cpu {

// I images of height x width, N Gaussians per image.
//
// Channels: D colour/feature channels (D >= 0) and, when `depth_channel` is set, one depth channel
// after them, so a pixel of the render has D + has_depth() channels (at least one). The flag, not
// the `depths` pointer, says whether the channel exists: with N = 0 the depths tensor is empty and
// its data pointer may be null, while the render still has (and must write) the depth channel. Image i reads colour
// row i / (I / Jc) of colors [Jc, N, D] (Jc = S scenes shares one row between the C cameras of a
// scene, Jc = I gives each image its own) and opacity row i / (I / Jo) of opacities [Jo, N]; depths
// are per image, [I, N]. The depth channel's background is 0. With expected_depth the depth channel
// is divided by max(alpha, kExpectedDepthMinAlpha) ("ED"), otherwise it is the weighted sum ("D").
template <typename T>
struct RasterArgs {
  int64_t I = 0, N = 0, D = 0, Jc = 1, Jo = 1;
  int64_t width = 0, height = 0, tile_size = 16;
  const T* means2d = nullptr;      // [I, N, 2]
  const T* conics = nullptr;       // [I, N, 3]
  const T* colors = nullptr;       // [Jc, N, D]; nullptr when D == 0
  const T* opacities = nullptr;    // [Jo, N]
  const T* depths = nullptr;       // [I, N] when depth_channel (may be nullptr when N == 0)
  bool depth_channel = false;      // the render has a depth channel after the D channels
  bool expected_depth = false;     // divide the depth channel by max(alpha, 1e-10)
  const T* backgrounds = nullptr;  // [I, D] or nullptr (zero background)
  const int64_t* tile_offsets = nullptr;  // [I, tiles_y, tiles_x] start of each tile's range
  const int32_t* flat_ids = nullptr;      // [M] Gaussian index n, sorted by (image, tile, depth, n)
  int64_t M = 0;

  bool has_depth() const { return depth_channel; }
  int64_t out_channels() const { return D + (has_depth() ? 1 : 0); }
  int64_t tiles_x() const { return (width + tile_size - 1) / tile_size; }
  int64_t tiles_y() const { return (height + tile_size - 1) / tile_size; }
  int64_t tiles() const { return tiles_x() * tiles_y(); }
  int64_t range_end(int64_t item) const { return item + 1 < I * tiles() ? tile_offsets[item + 1] : M; }
  // Whether no Gaussian touches the item's tile (its range of flat_ids is empty).
  bool tile_is_empty(int64_t item) const { return range_end(item) == tile_offsets[item]; }
  // Where work item `item` (image-major over the tiles) lies: its image and its pixel rectangle
  // [x0, x0 + tw) x [y0, y0 + th) (partial at the right and bottom borders).
  struct TileRect {
    int64_t image, x0, y0, tw, th;
  };
  TileRect tile_rect(int64_t item) const {
    const int64_t t = item % tiles(), x0 = (t % tiles_x()) * tile_size, y0 = (t / tiles_x()) * tile_size;
    return {item / tiles(), x0, y0, std::min(tile_size, width - x0), std::min(tile_size, height - y0)};
  }
  int64_t color_row(int64_t image) const { return image / (I / Jc); }
  int64_t opacity_row(int64_t image) const { return image / (I / Jo); }
  // (image, tile) items per parallel chunk, from the average work of an item (list length x pixels):
  // small renders run inline, since a parallel region costs more than they do.
  // A render whose whole work is below kSerialWork (about a millisecond on one core) runs as one
  // chunk, i.e. inline: a parallel region then gains a fraction of a millisecond on an idle core,
  // but waits a whole scheduler slice for its second thread whenever another process holds that
  // core (scene (b) of issue 9 took 80 ms on 2 threads against 3 ms on one).
  static constexpr int64_t kSerialWork = int64_t(1) << 23;
  int64_t items_grain() const {
    const int64_t items = std::max<int64_t>(I * tiles(), 1);
    const int64_t work = (M / items + 1) * tile_size * tile_size * (out_channels() / 4 + 4);
    if (work * items < kSerialWork) return items;
    return std::max<int64_t>(1, (int64_t(1) << 18) / work);
  }
};

// Gradient outputs, zero on entry. Shapes as the inputs in RasterArgs.
template <typename T>
struct RasterGrads {
  T* v_means2d = nullptr;      // [I, N, 2]
  T* v_conics = nullptr;       // [I, N, 3]
  T* v_colors = nullptr;       // [Jc, N, D]; unused when D == 0
  T* v_opacities = nullptr;    // [Jo, N]
  T* v_depths = nullptr;       // [I, N]; unused without a depth channel
  T* v_backgrounds = nullptr;  // [I, D] or nullptr (no gradient wanted / no backgrounds)
  // [I, N, 2] or nullptr (not asked): gsplat's absgrad, per Gaussian the sum over the pixels it
  // touches of |that pixel's term of v_means2d|, per component (AbsGS densification reads it).
  T* v_means2d_abs = nullptr;
};

// Expected depth divides by max(alpha, this), as gsplat does.
constexpr double kExpectedDepthMinAlpha = 1e-10;

}  // namespace cpu
}  // namespace geal_splat
