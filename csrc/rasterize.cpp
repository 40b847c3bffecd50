// Rasterize-to-pixels op driver: checks (including the consistency of tile_offsets / flat_ids, so
// a direct call with hand-made ranges cannot read out of bounds), allocation, dtype dispatch.
#include "rasterize.h"

#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include "checks.h"
#include "cpu/rasterize_cpu.h"

namespace geal_splat {
namespace {

struct Checked {
  at::Tensor means2d, conics, colors, opacities, backgrounds, tile_offsets, flat_ids;
  int64_t I, N, D, Jc, Jo, M;
};

Checked check_raster_inputs(const at::Tensor& means2d, const at::Tensor& conics, const at::Tensor& colors,
                            const at::Tensor& opacities, const c10::optional<at::Tensor>& backgrounds,
                            const at::Tensor& tile_offsets, const at::Tensor& flat_ids, int64_t width,
                            int64_t height, int64_t tile_size, bool check_values) {
  TORCH_CHECK(means2d.dim() == 3 && means2d.size(2) == 2, "means2d must be [I, N, 2], got ", means2d.sizes());
  const auto dtype = means2d.scalar_type();
  TORCH_CHECK(dtype == at::kFloat || dtype == at::kDouble, "means2d must be float32 or float64, got ", dtype);
  Checked r;
  r.I = means2d.size(0);
  r.N = means2d.size(1);
  check_cpu_float(means2d, "means2d", dtype);
  check_cpu_float(conics, "conics", dtype);
  check_cpu_float(colors, "colors", dtype);
  check_cpu_float(opacities, "opacities", dtype);
  check_shape(conics, "conics", {r.I, r.N, 3});
  TORCH_CHECK(colors.dim() == 3 && colors.size(1) == r.N && colors.size(2) >= 1 && colors.size(0) > 0 &&
                  r.I % colors.size(0) == 0,
              "colors must be [J, N, D] with N = ", r.N, ", D >= 1 and J dividing I = ", r.I, ", got ", colors.sizes());
  TORCH_CHECK(opacities.dim() == 2 && opacities.size(1) == r.N && opacities.size(0) > 0 && r.I % opacities.size(0) == 0,
              "opacities must be [J, N] with N = ", r.N, " and J dividing I = ", r.I, ", got ", opacities.sizes());
  r.D = colors.size(2);
  r.Jc = colors.size(0);
  r.Jo = opacities.size(0);
  TORCH_CHECK(width > 0 && height > 0, "width and height must be positive, got ", width, "x", height);
  TORCH_CHECK(tile_size == 8 || tile_size == 16 || tile_size == 32, "tile_size must be 8, 16 or 32, got ", tile_size);
  const int64_t tx = (width + tile_size - 1) / tile_size, ty = (height + tile_size - 1) / tile_size;
  TORCH_CHECK(tile_offsets.device().is_cpu() && tile_offsets.scalar_type() == at::kLong,
              "tile_offsets must be a CPU int64 tensor");
  check_shape(tile_offsets, "tile_offsets", {r.I, ty, tx});
  TORCH_CHECK(flat_ids.device().is_cpu() && flat_ids.scalar_type() == at::kInt && flat_ids.dim() == 1,
              "flat_ids must be a 1-D CPU int32 tensor");
  r.M = flat_ids.size(0);
  r.means2d = means2d.contiguous();
  r.conics = conics.contiguous();
  r.colors = colors.contiguous();
  r.opacities = opacities.contiguous();
  r.tile_offsets = tile_offsets.contiguous();
  r.flat_ids = flat_ids.contiguous();
  if (backgrounds.has_value() && backgrounds->defined()) {
    check_cpu_float(*backgrounds, "backgrounds", dtype);
    check_shape(*backgrounds, "backgrounds", {r.I, r.D});
    r.backgrounds = backgrounds->contiguous();
  }
  // NaN/Inf checks cost a pass over the inputs: the forward makes them, the backward (same
  // inputs, saved by autograd) skips them. Index consistency is always checked.
  if (check_values) {
    if (r.backgrounds.defined()) check_finite(r.backgrounds, "backgrounds");
    check_finite(r.means2d, "means2d");
    check_finite(r.conics, "conics");
    check_finite(r.colors, "colors");
    check_finite(r.opacities, "opacities");
  }
  if (r.tile_offsets.numel() > 0) {
    const at::Tensor flat = r.tile_offsets.reshape({-1});
    TORCH_CHECK(flat[0].item<int64_t>() == 0 && flat[-1].item<int64_t>() <= r.M &&
                    (flat.numel() < 2 || (flat.slice(0, 1) >= flat.slice(0, 0, -1)).all().item<bool>()),
                "tile_offsets must be non-decreasing from 0 to at most len(flat_ids) = ", r.M);
  }
  if (r.M > 0) {
    TORCH_CHECK(r.flat_ids.min().item<int32_t>() >= 0 && r.flat_ids.max().item<int32_t>() < r.N,
                "flat_ids must lie in [0, N) with N = ", r.N);
  }
  return r;
}

template <typename T>
cpu::RasterArgs<T> make_args(const Checked& c, int64_t width, int64_t height, int64_t tile_size) {
  cpu::RasterArgs<T> a;
  a.I = c.I; a.N = c.N; a.D = c.D; a.Jc = c.Jc; a.Jo = c.Jo;
  a.width = width; a.height = height; a.tile_size = tile_size;
  a.means2d = c.means2d.data_ptr<T>();
  a.conics = c.conics.data_ptr<T>();
  a.colors = c.colors.data_ptr<T>();
  a.opacities = c.opacities.data_ptr<T>();
  a.backgrounds = c.backgrounds.defined() ? c.backgrounds.data_ptr<T>() : nullptr;
  a.tile_offsets = c.tile_offsets.data_ptr<int64_t>();
  a.flat_ids = c.flat_ids.data_ptr<int32_t>();
  a.M = c.M;
  return a;
}

}  // namespace

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> rasterize_to_pixels(
    const at::Tensor& means2d, const at::Tensor& conics, const at::Tensor& colors, const at::Tensor& opacities,
    const c10::optional<at::Tensor>& backgrounds, const at::Tensor& tile_offsets, const at::Tensor& flat_ids,
    int64_t width, int64_t height, int64_t tile_size, int64_t topk) {
  const Checked c =
      check_raster_inputs(means2d, conics, colors, opacities, backgrounds, tile_offsets, flat_ids, width, height, tile_size,
                          true);
  TORCH_CHECK(topk >= 0, "topk must be >= 0, got ", topk);
  auto opts = c.means2d.options();
  at::Tensor out_colors = at::empty({c.I, height, width, c.D}, opts);
  at::Tensor out_alphas = at::empty({c.I, height, width, 1}, opts);
  at::Tensor topk_ids = at::empty({c.I, height, width, topk}, opts.dtype(at::kInt));
  at::Tensor topk_weights = at::empty({c.I, height, width, topk}, opts);
  AT_DISPATCH_FLOATING_TYPES(c.means2d.scalar_type(), "rasterize_to_pixels", [&] {
    const auto a = make_args<scalar_t>(c, width, height, tile_size);
    cpu::rasterize_forward(a, topk, out_colors.data_ptr<scalar_t>(), out_alphas.data_ptr<scalar_t>(),
                           topk > 0 ? topk_ids.data_ptr<int32_t>() : nullptr,
                           topk > 0 ? topk_weights.data_ptr<scalar_t>() : nullptr, AtParallelFor{});
  });
  return {out_colors, out_alphas, topk_ids, topk_weights};
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> rasterize_to_pixels_backward(
    const at::Tensor& means2d, const at::Tensor& conics, const at::Tensor& colors, const at::Tensor& opacities,
    const c10::optional<at::Tensor>& backgrounds, const at::Tensor& tile_offsets, const at::Tensor& flat_ids,
    int64_t width, int64_t height, int64_t tile_size, const at::Tensor& v_render_colors,
    const at::Tensor& v_render_alphas) {
  const Checked c =
      check_raster_inputs(means2d, conics, colors, opacities, backgrounds, tile_offsets, flat_ids, width, height, tile_size,
                          false);
  const auto dtype = c.means2d.scalar_type();
  check_cpu_float(v_render_colors, "v_render_colors", dtype);
  check_cpu_float(v_render_alphas, "v_render_alphas", dtype);
  check_shape(v_render_colors, "v_render_colors", {c.I, height, width, c.D});
  check_shape(v_render_alphas, "v_render_alphas", {c.I, height, width, 1});
  const at::Tensor v_out = v_render_colors.contiguous(), v_alpha = v_render_alphas.contiguous();
  auto opts = c.means2d.options();
  const int64_t tiles = c.tile_offsets.numel() / std::max<int64_t>(c.I, 1);
  // Per-intersection buffers: each (image, tile) work item owns (and fully writes) its rows, so no two threads write
  // the same element; they are summed per Gaussian in a fixed order afterwards.
  at::Tensor e_means2d = at::empty({c.M, 2}, opts), e_conics = at::empty({c.M, 3}, opts);
  // One colour row per image: the tile pass can sum colour gradients in place (same bits). Its
  // parallelism is per image, so it is used when there are enough images to share out.
  const int64_t threads = at::get_num_threads();
  const bool direct_colors = c.Jc == c.I && (threads == 1 || c.I >= 4 * threads);
  at::Tensor e_colors = at::empty({direct_colors ? 0 : c.M, c.D}, opts), e_opac = at::empty({c.M}, opts);
  const bool has_bg = c.backgrounds.defined();
  at::Tensor e_bg = has_bg ? at::empty({c.I * tiles, c.D}, opts) : at::Tensor();
  at::Tensor v_means2d = at::zeros({c.I, c.N, 2}, opts), v_conics = at::zeros({c.I, c.N, 3}, opts);
  at::Tensor v_colors = at::zeros({c.Jc, c.N, c.D}, opts), v_opac = at::zeros({c.Jo, c.N}, opts);
  at::Tensor v_bg = has_bg ? at::zeros({c.I, c.D}, opts) : at::zeros({0}, opts);
  AT_DISPATCH_FLOATING_TYPES(dtype, "rasterize_to_pixels_backward", [&] {
    const auto a = make_args<scalar_t>(c, width, height, tile_size);
    cpu::EntryGrads<scalar_t> eg{e_means2d.data_ptr<scalar_t>(), e_conics.data_ptr<scalar_t>(),
                                 e_colors.data_ptr<scalar_t>(), e_opac.data_ptr<scalar_t>(),
                                 has_bg ? e_bg.data_ptr<scalar_t>() : nullptr,
                                 direct_colors ? v_colors.data_ptr<scalar_t>() : nullptr};
    cpu::rasterize_backward_tiles(a, v_out.data_ptr<scalar_t>(), v_alpha.data_ptr<scalar_t>(), eg, AtParallelFor{});
    cpu::rasterize_backward_reduce(a, eg, v_means2d.data_ptr<scalar_t>(), v_conics.data_ptr<scalar_t>(),
                                   v_colors.data_ptr<scalar_t>(), v_opac.data_ptr<scalar_t>(),
                                   has_bg ? v_bg.data_ptr<scalar_t>() : nullptr, AtParallelFor{});
  });
  return {v_means2d, v_conics, v_colors, v_opac, v_bg};
}

TORCH_LIBRARY_IMPL(geal_splat, CPU, m) {
  m.impl("rasterize_to_pixels", &rasterize_to_pixels);
  m.impl("rasterize_to_pixels_backward", &rasterize_to_pixels_backward);
}

}  // namespace geal_splat
