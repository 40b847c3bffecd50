// Autograd for the differentiable ops (projection_ewa, rasterize_to_pixels), registered in C++ under
// the Autograd dispatch key.
//
// Why C++ and not torch.library.register_autograd: the Python wiring costs about 0.3 ms per op pair
// in the forward (autograd.Function.apply, schema default filling, setup_context) and as much again
// in the backward, which was a fifth of a small render's forward + backward. Each forward and
// backward here calls the op through the dispatcher, so torch.compile still traces them into the
// fake kernels registered in geal_splat/ops.py.
#include <ATen/core/dispatch/Dispatcher.h>
#include <torch/autograd.h>
#include <torch/library.h>

#include "projection.h"
#include "rasterize.h"

namespace geal_splat {
namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;
using OptTensor = c10::optional<at::Tensor>;

at::Tensor or_zeros(const at::Tensor& grad, at::IntArrayRef shape, const at::TensorOptions& opts) {
  return grad.defined() ? grad : at::zeros(shape, opts);
}

at::Tensor opt(const OptTensor& t) { return t.has_value() ? *t : at::Tensor(); }
OptTensor maybe(const at::Tensor& t) { return t.defined() ? OptTensor(t) : OptTensor(); }

class ProjectionFunction : public torch::autograd::Function<ProjectionFunction> {
 public:
  static variable_list forward(AutogradContext* ctx, const at::Tensor& means, const OptTensor& quats,
                               const OptTensor& scales, const OptTensor& covars, const at::Tensor& viewmats,
                               const at::Tensor& Ks, int64_t width, int64_t height, double eps2d, double near_plane,
                               double far_plane) {
    at::AutoDispatchBelowADInplaceOrView guard;
    static auto op = c10::Dispatcher::singleton()
                         .findSchemaOrThrow("geal_splat::projection_ewa", "")
                         .typed<decltype(projection_ewa)>();
    auto [means2d, conics, depths, radii] =
        op.call(means, quats, scales, covars, viewmats, Ks, width, height, eps2d, near_plane, far_plane);
    ctx->save_for_backward({means, opt(quats), opt(scales), opt(covars), viewmats, Ks});
    ctx->saved_data["width"] = width;
    ctx->saved_data["height"] = height;
    ctx->saved_data["eps2d"] = eps2d;
    ctx->saved_data["near_plane"] = near_plane;
    ctx->saved_data["far_plane"] = far_plane;
    ctx->mark_non_differentiable({radii});
    // backward() fills in the cotangents that are not given (or_zeros): autograd's own
    // materialisation would also fill one for radii on every backward.
    ctx->set_materialize_grads(false);
    return {means2d, conics, depths, radii};
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const at::Tensor &means = saved[0], &viewmats = saved[4], &Ks = saved[5];
    const OptTensor quats = maybe(saved[1]), scales = maybe(saved[2]), covars = maybe(saved[3]);
    const int64_t S = means.size(0), N = means.size(1), C = viewmats.size(1);
    const auto opts = means.options();
    static auto op = c10::Dispatcher::singleton()
                         .findSchemaOrThrow("geal_splat::projection_ewa_backward", "")
                         .typed<decltype(projection_ewa_backward)>();
    auto [v_means, v_quats, v_scales, v_covars] =
        op.call(means, quats, scales, covars, viewmats, Ks, ctx->saved_data["width"].toInt(),
                ctx->saved_data["height"].toInt(), ctx->saved_data["eps2d"].toDouble(),
                ctx->saved_data["near_plane"].toDouble(), ctx->saved_data["far_plane"].toDouble(),
                or_zeros(grads[0], {S, C, N, 2}, opts), or_zeros(grads[1], {S, C, N, 3}, opts),
                or_zeros(grads[2], {S, C, N}, opts));
    const bool cov = covars.has_value();
    return {v_means, cov ? at::Tensor() : v_quats, cov ? at::Tensor() : v_scales, cov ? v_covars : at::Tensor(),
            at::Tensor(), at::Tensor(), at::Tensor(), at::Tensor(), at::Tensor(), at::Tensor(), at::Tensor()};
  }
};

class RasterizeFunction : public torch::autograd::Function<RasterizeFunction> {
 public:
  static variable_list forward(AutogradContext* ctx, const at::Tensor& means2d, const at::Tensor& conics,
                               const OptTensor& colors, const at::Tensor& opacities, const OptTensor& depths,
                               const OptTensor& backgrounds, const at::Tensor& tile_offsets,
                               const at::Tensor& flat_ids, int64_t width, int64_t height, int64_t tile_size,
                               int64_t topk, bool expected_depth, bool keep_hits) {
    at::AutoDispatchBelowADInplaceOrView guard;
    static auto op = c10::Dispatcher::singleton()
                         .findSchemaOrThrow("geal_splat::rasterize_to_pixels", "")
                         .typed<decltype(rasterize_to_pixels)>();
    auto [render, alphas, topk_ids, topk_weights, hit_starts, hit_pixels, hit_values] =
        op.call(means2d, conics, colors, opacities, depths, backgrounds, tile_offsets, flat_ids, width, height,
                tile_size, topk, expected_depth, keep_hits);
    ctx->save_for_backward({means2d, conics, opt(colors), opacities, opt(depths), opt(backgrounds), tile_offsets,
                            flat_ids, hit_starts, hit_pixels, hit_values});
    ctx->saved_data["width"] = width;
    ctx->saved_data["height"] = height;
    ctx->saved_data["tile_size"] = tile_size;
    ctx->saved_data["expected_depth"] = expected_depth;
    ctx->mark_non_differentiable({topk_ids, topk_weights, hit_starts, hit_pixels, hit_values});
    // backward() fills in the render and alpha cotangents when they are not given (or_zeros).
    // Autograd's own materialisation would allocate and zero-fill a cotangent for every output on
    // every backward, the hit log's [2, hits] values included: for scene (b) of issue 9 a fill large
    // enough for a parallel region, whose OpenMP worker then spun for ~20 ms on a contended core.
    ctx->set_materialize_grads(false);
    return {render, alphas, topk_ids, topk_weights, hit_starts, hit_pixels, hit_values};
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto s = ctx->get_saved_variables();
    const at::Tensor& means2d = s[0];
    const OptTensor colors = maybe(s[2]), depths = maybe(s[4]), backgrounds = maybe(s[5]);
    const int64_t width = ctx->saved_data["width"].toInt(), height = ctx->saved_data["height"].toInt();
    const int64_t I = means2d.size(0);
    const int64_t D = (colors ? colors->size(-1) : 0) + (depths ? 1 : 0);
    const auto opts = means2d.options();
    static auto op = c10::Dispatcher::singleton()
                         .findSchemaOrThrow("geal_splat::rasterize_to_pixels_backward", "")
                         .typed<decltype(rasterize_to_pixels_backward)>();
    auto [v_means2d, v_conics, v_colors, v_opacities, v_depths, v_backgrounds, v_means2d_abs] =
        op.call(means2d, s[1], colors, s[3], depths, backgrounds, s[6], s[7], width, height,
                ctx->saved_data["tile_size"].toInt(), ctx->saved_data["expected_depth"].toBool(),
                or_zeros(grads[0], {I, height, width, D}, opts), or_zeros(grads[1], {I, height, width, 1}, opts),
                maybe(s[8]), maybe(s[9]), maybe(s[10]), false);
    return {v_means2d,
            v_conics,
            colors ? v_colors : at::Tensor(),
            v_opacities,
            depths ? v_depths : at::Tensor(),
            backgrounds ? v_backgrounds : at::Tensor(),
            at::Tensor(), at::Tensor(), at::Tensor(), at::Tensor(), at::Tensor(), at::Tensor(), at::Tensor(),
            at::Tensor()};
  }
};

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> projection_autograd(
    const at::Tensor& means, const OptTensor& quats, const OptTensor& scales, const OptTensor& covars,
    const at::Tensor& viewmats, const at::Tensor& Ks, int64_t width, int64_t height, double eps2d, double near_plane,
    double far_plane) {
  auto out = ProjectionFunction::apply(means, quats, scales, covars, viewmats, Ks, width, height, eps2d, near_plane,
                                       far_plane);
  return {out[0], out[1], out[2], out[3]};
}

RasterizeOutputs rasterize_autograd(const at::Tensor& means2d, const at::Tensor& conics, const OptTensor& colors,
                                    const at::Tensor& opacities, const OptTensor& depths, const OptTensor& backgrounds,
                                    const at::Tensor& tile_offsets, const at::Tensor& flat_ids, int64_t width,
                                    int64_t height, int64_t tile_size, int64_t topk, bool expected_depth,
                                    bool keep_hits) {
  auto out = RasterizeFunction::apply(means2d, conics, colors, opacities, depths, backgrounds, tile_offsets, flat_ids,
                                      width, height, tile_size, topk, expected_depth, keep_hits);
  return {out[0], out[1], out[2], out[3], out[4], out[5], out[6]};
}

}  // namespace

TORCH_LIBRARY_IMPL(geal_splat, Autograd, m) {
  m.impl("projection_ewa", &projection_autograd);
  m.impl("rasterize_to_pixels", &rasterize_autograd);
}

}  // namespace geal_splat
