// EWA projection op driver: checks, allocation, dtype dispatch; the math is in cpu/projection_cpu.h.
#include "projection.h"

#include <ATen/Dispatch.h>
#include <torch/library.h>

#include "checks.h"
#include "cpu/projection_args.h"
#include "isa_dispatch.h"

namespace geal_splat {
namespace {

struct Checked {
  at::Tensor means, quats, scales, covars, viewmats, Ks;
  int64_t S, C, N;
  bool use_covars;
};

Checked check_projection_inputs(const at::Tensor& means, const c10::optional<at::Tensor>& quats,
                                const c10::optional<at::Tensor>& scales, const c10::optional<at::Tensor>& covars,
                                const at::Tensor& viewmats, const at::Tensor& Ks, int64_t width, int64_t height) {
  TORCH_CHECK(means.dim() == 3 && means.size(2) == 3, "means must be [S, N, 3], got ", means.sizes());
  const auto dtype = means.scalar_type();
  TORCH_CHECK(dtype == at::kFloat || dtype == at::kDouble, "means must be float32 or float64, got ", dtype);
  check_cpu_float(means, "means", dtype);
  const int64_t S = means.size(0), N = means.size(1);
  TORCH_CHECK(viewmats.dim() == 4 && viewmats.size(0) == S && viewmats.size(2) == 4 && viewmats.size(3) == 4,
              "viewmats must be [S, C, 4, 4] with S = ", S, ", got ", viewmats.sizes());
  const int64_t C = viewmats.size(1);
  check_cpu_float(viewmats, "viewmats", dtype);
  check_cpu_float(Ks, "Ks", dtype);
  check_shape(Ks, "Ks", {S, C, 3, 3});
  TORCH_CHECK(width > 0 && height > 0, "width and height must be positive, got ", width, "x", height);
  Checked r;
  r.S = S; r.C = C; r.N = N;
  r.use_covars = covars.has_value() && covars->defined();
  if (r.use_covars) {
    check_cpu_float(*covars, "covars", dtype);
    check_shape(*covars, "covars", {S, N, 3, 3});
    r.covars = covars->contiguous();
    check_finite(r.covars, "covars");
    check_covariances(r.covars, "covars");
  } else {
    TORCH_CHECK(quats.has_value() && quats->defined() && scales.has_value() && scales->defined(),
                "give quats and scales, or covars");
    check_cpu_float(*quats, "quats", dtype);
    check_cpu_float(*scales, "scales", dtype);
    check_shape(*quats, "quats", {S, N, 4});
    check_shape(*scales, "scales", {S, N, 3});
    r.quats = quats->contiguous();
    r.scales = scales->contiguous();
    check_finite(r.quats, "quats");
    check_finite(r.scales, "scales");
  }
  r.means = means.contiguous();
  r.viewmats = viewmats.contiguous();
  r.Ks = Ks.contiguous();
  check_finite(r.means, "means");
  check_finite(r.viewmats, "viewmats");
  check_finite(r.Ks, "Ks");
  return r;
}

template <typename T>
cpu::ProjectionArgs<T> make_args(const Checked& c, int64_t width, int64_t height, double eps2d, double near_plane,
                                 double far_plane) {
  cpu::ProjectionArgs<T> a;
  a.S = c.S; a.C = c.C; a.N = c.N;
  a.means = c.means.data_ptr<T>();
  if (c.use_covars) {
    a.covars = c.covars.data_ptr<T>();
  } else {
    a.quats = c.quats.data_ptr<T>();
    a.scales = c.scales.data_ptr<T>();
  }
  a.viewmats = c.viewmats.data_ptr<T>();
  a.Ks = c.Ks.data_ptr<T>();
  a.width = width; a.height = height;
  a.eps2d = T(eps2d); a.near_plane = T(near_plane); a.far_plane = T(far_plane);
  return a;
}

}  // namespace

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> projection_ewa(
    const at::Tensor& means, const c10::optional<at::Tensor>& quats, const c10::optional<at::Tensor>& scales,
    const c10::optional<at::Tensor>& covars, const at::Tensor& viewmats, const at::Tensor& Ks, int64_t width,
    int64_t height, double eps2d, double near_plane, double far_plane) {
  const Checked c = check_projection_inputs(means, quats, scales, covars, viewmats, Ks, width, height);
  auto opts = c.means.options();
  at::Tensor means2d = at::empty({c.S, c.C, c.N, 2}, opts);
  at::Tensor conics = at::empty({c.S, c.C, c.N, 3}, opts);
  at::Tensor depths = at::empty({c.S, c.C, c.N}, opts);
  at::Tensor radii = at::empty({c.S, c.C, c.N, 2}, opts.dtype(at::kInt));
  AT_DISPATCH_FLOATING_TYPES(c.means.scalar_type(), "projection_ewa", [&] {
    const auto a = make_args<scalar_t>(c, width, height, eps2d, near_plane, far_plane);
    raster_kernels().of<scalar_t>().project_forward(a, means2d.data_ptr<scalar_t>(), conics.data_ptr<scalar_t>(),
                                                    depths.data_ptr<scalar_t>(), radii.data_ptr<int32_t>(),
                                                    at_parallel_for());
  });
  return {means2d, conics, depths, radii};
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> projection_ewa_backward(
    const at::Tensor& means, const c10::optional<at::Tensor>& quats, const c10::optional<at::Tensor>& scales,
    const c10::optional<at::Tensor>& covars, const at::Tensor& viewmats, const at::Tensor& Ks, int64_t width,
    int64_t height, double eps2d, double near_plane, double far_plane, const at::Tensor& v_means2d,
    const at::Tensor& v_conics, const at::Tensor& v_depths) {
  const Checked c = check_projection_inputs(means, quats, scales, covars, viewmats, Ks, width, height);
  const auto dtype = c.means.scalar_type();
  check_cpu_float(v_means2d, "v_means2d", dtype);
  check_cpu_float(v_conics, "v_conics", dtype);
  check_cpu_float(v_depths, "v_depths", dtype);
  check_shape(v_means2d, "v_means2d", {c.S, c.C, c.N, 2});
  check_shape(v_conics, "v_conics", {c.S, c.C, c.N, 3});
  check_shape(v_depths, "v_depths", {c.S, c.C, c.N});
  const at::Tensor vm2 = v_means2d.contiguous(), vcon = v_conics.contiguous(), vdep = v_depths.contiguous();
  auto opts = c.means.options();
  at::Tensor v_means = at::empty({c.S, c.N, 3}, opts);
  at::Tensor v_quats = c.use_covars ? at::empty({0}, opts) : at::empty({c.S, c.N, 4}, opts);
  at::Tensor v_scales = c.use_covars ? at::empty({0}, opts) : at::empty({c.S, c.N, 3}, opts);
  at::Tensor v_covars = c.use_covars ? at::empty({c.S, c.N, 3, 3}, opts) : at::empty({0}, opts);
  AT_DISPATCH_FLOATING_TYPES(dtype, "projection_ewa_backward", [&] {
    const auto a = make_args<scalar_t>(c, width, height, eps2d, near_plane, far_plane);
    raster_kernels().of<scalar_t>().project_backward(
        a, vm2.data_ptr<scalar_t>(), vcon.data_ptr<scalar_t>(), vdep.data_ptr<scalar_t>(), v_means.data_ptr<scalar_t>(),
        c.use_covars ? nullptr : v_quats.data_ptr<scalar_t>(), c.use_covars ? nullptr : v_scales.data_ptr<scalar_t>(),
        c.use_covars ? v_covars.data_ptr<scalar_t>() : nullptr, at_parallel_for());
  });
  return {v_means, v_quats, v_scales, v_covars};
}

TORCH_LIBRARY_IMPL(geal_splat, CPU, m) {
  m.impl("projection_ewa", &projection_ewa);
  m.impl("projection_ewa_backward", &projection_ewa_backward);
}

}  // namespace geal_splat
