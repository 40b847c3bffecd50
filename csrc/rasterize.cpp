// Rasterize-to-pixels op driver: checks (including the consistency of tile_offsets / flat_ids, so
// a direct call with hand-made ranges cannot read out of bounds), allocation, dtype dispatch; the
// kernels are the ISA path's in use (isa_dispatch.h).
#include "rasterize.h"

#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include "checks.h"
#include "cpu/raster_kernels.h"
#include "isa_dispatch.h"
#include "large_alloc.h"

#include <memory>

namespace geal_splat {
namespace {

struct Checked {
  at::Tensor means2d, conics, colors, opacities, depths, backgrounds, tile_offsets, flat_ids;
  int64_t I, N, D, Jc, Jo, M;
  int64_t out_channels() const { return D + (depths.defined() ? 1 : 0); }
};

// tile_offsets must be non-decreasing from 0 to at most M, flat_ids in [0, N): one pass each over
// the raw values (tensor ops and .item() syncs here cost more than a small render).
void check_ranges(const Checked& r) {
  const int64_t* off = r.tile_offsets.data_ptr<int64_t>();
  const int64_t n_off = r.tile_offsets.numel();
  bool ok = n_off == 0 || (off[0] == 0 && off[n_off - 1] <= r.M);
  for (int64_t k = 1; ok && k < n_off; ++k) ok = off[k] >= off[k - 1];
  TORCH_CHECK(ok, "tile_offsets must be non-decreasing from 0 to at most len(flat_ids) = ", r.M);
  const int32_t* ids = r.flat_ids.data_ptr<int32_t>();
  const int64_t n = r.N;
  int bad = 0;
#pragma omp simd reduction(| : bad)
  for (int64_t e = 0; e < r.M; ++e) bad |= (ids[e] < 0) | (ids[e] >= n);
  TORCH_CHECK(!bad, "flat_ids must lie in [0, N) with N = ", r.N);
}

Checked check_raster_inputs(const at::Tensor& means2d, const at::Tensor& conics, const c10::optional<at::Tensor>& colors,
                            const at::Tensor& opacities, const c10::optional<at::Tensor>& depths,
                            const c10::optional<at::Tensor>& backgrounds, const at::Tensor& tile_offsets,
                            const at::Tensor& flat_ids, int64_t width, int64_t height, int64_t tile_size,
                            bool check_values) {
  TORCH_CHECK(means2d.dim() == 3 && means2d.size(2) == 2, "means2d must be [I, N, 2], got ", means2d.sizes());
  const auto dtype = means2d.scalar_type();
  TORCH_CHECK(dtype == at::kFloat || dtype == at::kDouble, "means2d must be float32 or float64, got ", dtype);
  Checked r;
  r.I = means2d.size(0);
  r.N = means2d.size(1);
  check_cpu_float(means2d, "means2d", dtype);
  check_cpu_float(conics, "conics", dtype);
  check_cpu_float(opacities, "opacities", dtype);
  check_shape(conics, "conics", {r.I, r.N, 3});
  const bool has_colors = colors.has_value() && colors->defined();
  const bool has_depths = depths.has_value() && depths->defined();
  TORCH_CHECK(has_colors || has_depths, "colors or depths must be given (a render needs at least one channel)");
  r.D = 0;
  r.Jc = 1;
  if (has_colors) {
    check_cpu_float(*colors, "colors", dtype);
    TORCH_CHECK(colors->dim() == 3 && colors->size(1) == r.N && colors->size(2) >= 1 && colors->size(0) > 0 &&
                    r.I % colors->size(0) == 0,
                "colors must be [J, N, D] with N = ", r.N, ", D >= 1 and J dividing I = ", r.I, ", got ",
                colors->sizes());
    r.D = colors->size(2);
    r.Jc = colors->size(0);
    r.colors = colors->contiguous();
  }
  if (has_depths) {
    check_cpu_float(*depths, "depths", dtype);
    check_shape(*depths, "depths", {r.I, r.N});
    r.depths = depths->contiguous();
  }
  TORCH_CHECK(opacities.dim() == 2 && opacities.size(1) == r.N && opacities.size(0) > 0 && r.I % opacities.size(0) == 0,
              "opacities must be [J, N] with N = ", r.N, " and J dividing I = ", r.I, ", got ", opacities.sizes());
  r.Jo = opacities.size(0);
  TORCH_CHECK(width > 0 && height > 0, "width and height must be positive, got ", width, "x", height);
  TORCH_CHECK(tile_size == 8 || tile_size == 16 || tile_size == 32, "tile_size must be 8, 16 or 32, got ", tile_size);
  check_output_size(r.I, width, height, 2);  // the smallest render (1 channel + alpha)
  const int64_t tx = (width + tile_size - 1) / tile_size, ty = (height + tile_size - 1) / tile_size;
  TORCH_CHECK(tile_offsets.device().is_cpu() && tile_offsets.scalar_type() == at::kLong,
              "tile_offsets must be a CPU int64 tensor");
  check_shape(tile_offsets, "tile_offsets", {r.I, ty, tx});
  TORCH_CHECK(flat_ids.device().is_cpu() && flat_ids.scalar_type() == at::kInt && flat_ids.dim() == 1,
              "flat_ids must be a 1-D CPU int32 tensor");
  r.M = flat_ids.size(0);
  r.means2d = means2d.contiguous();
  r.conics = conics.contiguous();
  r.opacities = opacities.contiguous();
  r.tile_offsets = tile_offsets.contiguous();
  r.flat_ids = flat_ids.contiguous();
  if (backgrounds.has_value() && backgrounds->defined()) {
    TORCH_CHECK(has_colors, "backgrounds need colors (the depth channel's background is 0)");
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
    if (r.colors.defined()) check_finite(r.colors, "colors");
    if (r.depths.defined()) check_finite(r.depths, "depths");
    check_finite(r.opacities, "opacities");
  }
  check_ranges(r);
  return r;
}

// A hit log whose starts or pixels do not fit these tile lists (checked before and during the backward).
constexpr const char* kForeignLog =
    "hit_starts / hit_pixels do not match tile_offsets and flat_ids (pass the forward's own log)";

template <typename T>
cpu::RasterArgs<T> make_args(const Checked& c, int64_t width, int64_t height, int64_t tile_size, bool expected_depth) {
  cpu::RasterArgs<T> a;
  a.I = c.I; a.N = c.N; a.D = c.D; a.Jc = c.Jc; a.Jo = c.Jo;
  a.width = width; a.height = height; a.tile_size = tile_size;
  a.means2d = c.means2d.data_ptr<T>();
  a.conics = c.conics.data_ptr<T>();
  a.colors = c.colors.defined() ? c.colors.data_ptr<T>() : nullptr;
  a.opacities = c.opacities.data_ptr<T>();
  a.depths = c.depths.defined() ? c.depths.data_ptr<T>() : nullptr;
  a.depth_channel = c.depths.defined();  // also when N == 0 (an empty tensor's data pointer may be null)
  a.expected_depth = expected_depth;
  a.backgrounds = c.backgrounds.defined() ? c.backgrounds.data_ptr<T>() : nullptr;
  a.tile_offsets = c.tile_offsets.data_ptr<int64_t>();
  a.flat_ids = c.flat_ids.data_ptr<int32_t>();
  a.M = c.M;
  return a;
}

}  // namespace

RasterizeOutputs rasterize_to_pixels(const at::Tensor& means2d, const at::Tensor& conics,
                                     const c10::optional<at::Tensor>& colors, const at::Tensor& opacities,
                                     const c10::optional<at::Tensor>& depths,
                                     const c10::optional<at::Tensor>& backgrounds, const at::Tensor& tile_offsets,
                                     const at::Tensor& flat_ids, int64_t width, int64_t height, int64_t tile_size,
                                     int64_t topk, bool expected_depth, bool keep_hits) {
  const Checked c = check_raster_inputs(means2d, conics, colors, opacities, depths, backgrounds, tile_offsets, flat_ids,
                                        width, height, tile_size, true);
  TORCH_CHECK(topk >= 0, "topk must be >= 0, got ", topk);
  check_output_size(c.I, width, height, c.out_channels() + 1 + 2 * topk);
  auto opts = c.means2d.options();
  at::Tensor out_colors = empty_large({c.I, height, width, c.out_channels()}, opts);
  at::Tensor out_alphas = at::empty({c.I, height, width, 1}, opts);
  at::Tensor topk_ids = empty_large({c.I, height, width, topk}, opts.dtype(at::kInt));
  at::Tensor topk_weights = empty_large({c.I, height, width, topk}, opts);
  const int64_t max_hits = cpu::hit_log_budget(at::get_num_threads());
  const bool logging = keep_hits && cpu::hit_log_worth_keeping(c.M, max_hits);
  at::Tensor hit_starts = at::empty({logging ? c.M + 1 : 0}, opts.dtype(at::kLong));
  at::Tensor hit_pixels, hit_values;
  AT_DISPATCH_FLOATING_TYPES(c.means2d.scalar_type(), "rasterize_to_pixels", [&] {
    const auto a = make_args<scalar_t>(c, width, height, tile_size, expected_depth);
    using Builder = cpu::HitLogBuilder<scalar_t>;
    std::unique_ptr<Builder> log;
    if (logging) log = std::make_unique<Builder>(a, hit_starts.data_ptr<int64_t>(), max_hits);
    raster_kernels().of<scalar_t>().forward(a, topk, out_colors.data_ptr<scalar_t>(), out_alphas.data_ptr<scalar_t>(),
                                            topk > 0 ? topk_ids.data_ptr<int32_t>() : nullptr,
                                            topk > 0 ? topk_weights.data_ptr<scalar_t>() : nullptr, at_parallel_for(),
                                            log.get());
    if (log && !log->overflowed()) {
      hit_pixels = at::empty({log->total()}, opts.dtype(at::kShort));
      hit_values = at::empty({2, log->total()}, opts);
      log->write(hit_pixels.data_ptr<int16_t>(), hit_values.data_ptr<scalar_t>(),
                 hit_values.data_ptr<scalar_t>() + log->total(), AtParallelFor{});
    } else if (log) {
      hit_starts = at::empty({0}, opts.dtype(at::kLong));  // overflowed: the backward replays
    }
  });
  if (!hit_pixels.defined()) {
    hit_pixels = at::empty({0}, opts.dtype(at::kShort));
    hit_values = at::empty({2, 0}, opts);
  }
  return {out_colors, out_alphas, topk_ids, topk_weights, hit_starts, hit_pixels, hit_values};
}

RasterizeBackwardOutputs rasterize_to_pixels_backward(
    const at::Tensor& means2d, const at::Tensor& conics, const c10::optional<at::Tensor>& colors,
    const at::Tensor& opacities, const c10::optional<at::Tensor>& depths, const c10::optional<at::Tensor>& backgrounds,
    const at::Tensor& tile_offsets, const at::Tensor& flat_ids, int64_t width, int64_t height, int64_t tile_size,
    bool expected_depth, const at::Tensor& v_render_colors, const at::Tensor& v_render_alphas,
    const c10::optional<at::Tensor>& hit_starts, const c10::optional<at::Tensor>& hit_pixels,
    const c10::optional<at::Tensor>& hit_values, bool absgrad) {
  const Checked c = check_raster_inputs(means2d, conics, colors, opacities, depths, backgrounds, tile_offsets, flat_ids,
                                        width, height, tile_size, false);
  // The forward's hit log, when it kept one (hit_starts has M + 1 values); otherwise a replay.
  const bool has_log = hit_starts.has_value() && hit_starts->defined() && hit_starts->numel() > 0;
  at::Tensor log_starts, log_pixels, log_values;
  if (has_log) {
    TORCH_CHECK(hit_pixels.has_value() && hit_pixels->defined() && hit_values.has_value() && hit_values->defined(),
                "hit_pixels and hit_values must be given with hit_starts");
    TORCH_CHECK(hit_starts->device().is_cpu() && hit_starts->scalar_type() == at::kLong && hit_starts->dim() == 1,
                "hit_starts must be a 1-D CPU int64 tensor");
    TORCH_CHECK(hit_pixels->device().is_cpu() && hit_pixels->scalar_type() == at::kShort && hit_pixels->dim() == 1,
                "hit_pixels must be a 1-D CPU int16 tensor");
    check_cpu_float(*hit_values, "hit_values", c.means2d.scalar_type());
    check_shape(*hit_values, "hit_values", {2, hit_pixels->size(0)});
    log_starts = hit_starts->contiguous();
    log_pixels = hit_pixels->contiguous();
    log_values = hit_values->contiguous();
  }
  const auto dtype = c.means2d.scalar_type();
  check_cpu_float(v_render_colors, "v_render_colors", dtype);
  check_cpu_float(v_render_alphas, "v_render_alphas", dtype);
  check_shape(v_render_colors, "v_render_colors", {c.I, height, width, c.out_channels()});
  check_shape(v_render_alphas, "v_render_alphas", {c.I, height, width, 1});
  const at::Tensor v_out = v_render_colors.contiguous(), v_alpha = v_render_alphas.contiguous();
  auto opts = c.means2d.options();
  at::Tensor v_means2d = at::zeros({c.I, c.N, 2}, opts), v_conics = at::zeros({c.I, c.N, 3}, opts);
  at::Tensor v_colors = c.colors.defined() ? at::zeros({c.Jc, c.N, c.D}, opts) : at::zeros({0}, opts);
  at::Tensor v_opac = at::zeros({c.Jo, c.N}, opts);
  at::Tensor v_depths = c.depths.defined() ? at::zeros({c.I, c.N}, opts) : at::zeros({0}, opts);
  at::Tensor v_bg = c.backgrounds.defined() ? at::zeros({c.I, c.D}, opts) : at::zeros({0}, opts);
  at::Tensor v_means2d_abs = absgrad ? at::zeros({c.I, c.N, 2}, opts) : at::zeros({0}, opts);
  AT_DISPATCH_FLOATING_TYPES(dtype, "rasterize_to_pixels_backward", [&] {
    const auto a = make_args<scalar_t>(c, width, height, tile_size, expected_depth);
    cpu::RasterGrads<scalar_t> g;
    g.v_means2d = v_means2d.data_ptr<scalar_t>();
    g.v_conics = v_conics.data_ptr<scalar_t>();
    g.v_colors = c.colors.defined() ? v_colors.data_ptr<scalar_t>() : nullptr;
    g.v_opacities = v_opac.data_ptr<scalar_t>();
    g.v_depths = c.depths.defined() ? v_depths.data_ptr<scalar_t>() : nullptr;
    g.v_backgrounds = c.backgrounds.defined() ? v_bg.data_ptr<scalar_t>() : nullptr;
    g.v_means2d_abs = absgrad ? v_means2d_abs.data_ptr<scalar_t>() : nullptr;
    cpu::HitLogView<scalar_t> log;
    if (has_log) {
      const int64_t H = log_pixels.size(0);
      log = {log_starts.data_ptr<int64_t>(), log_pixels.data_ptr<int16_t>(), log_values.data_ptr<scalar_t>(),
             log_values.data_ptr<scalar_t>() + H, H};
      TORCH_CHECK(cpu::hit_log_starts_are_valid(a, log, log_starts.numel(), H), kForeignLog);
    }
    const bool log_fits = raster_kernels().of<scalar_t>().backward(a, v_out.data_ptr<scalar_t>(), v_alpha.data_ptr<scalar_t>(),
                                                                   g, at::get_num_threads(), at_parallel_for(),
                                                                   has_log ? &log : nullptr);
    TORCH_CHECK(log_fits, kForeignLog);
  });
  return {v_means2d, v_conics, v_colors, v_opac, v_depths, v_bg, v_means2d_abs};
}

TORCH_LIBRARY_IMPL(geal_splat, CPU, m) {
  m.impl("rasterize_to_pixels", &rasterize_to_pixels);
  m.impl("rasterize_to_pixels_backward", &rasterize_to_pixels_backward);
}

}  // namespace geal_splat
