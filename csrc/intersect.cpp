// Tile intersection op driver: checks, the two-pass allocation, dtype dispatch.
#include "intersect.h"

#include <ATen/Dispatch.h>
#include <torch/library.h>

#include "checks.h"
#include "cpu/intersect_cpu.h"
#include "isa_dispatch.h"

namespace geal_splat {

std::tuple<at::Tensor, at::Tensor> intersect_tiles(const at::Tensor& means2d_in, const at::Tensor& conics_in,
                                                   const at::Tensor& opacities_in, const at::Tensor& depths_in,
                                                   const at::Tensor& radii_in, int64_t width, int64_t height,
                                                   int64_t tile_size) {
  TORCH_CHECK(means2d_in.dim() == 3 && means2d_in.size(2) == 2, "means2d must be [I, N, 2], got ", means2d_in.sizes());
  const auto dtype = means2d_in.scalar_type();
  TORCH_CHECK(dtype == at::kFloat || dtype == at::kDouble, "means2d must be float32 or float64, got ", dtype);
  const int64_t I = means2d_in.size(0), N = means2d_in.size(1);
  check_cpu_float(means2d_in, "means2d", dtype);
  check_cpu_float(conics_in, "conics", dtype);
  check_cpu_float(opacities_in, "opacities", dtype);
  check_cpu_float(depths_in, "depths", dtype);
  check_shape(conics_in, "conics", {I, N, 3});
  check_shape(depths_in, "depths", {I, N});
  TORCH_CHECK(radii_in.device().is_cpu() && radii_in.scalar_type() == at::kInt, "radii must be a CPU int32 tensor");
  check_shape(radii_in, "radii", {I, N});
  TORCH_CHECK(opacities_in.dim() == 2 && opacities_in.size(1) == N && opacities_in.size(0) > 0 &&
                  I % opacities_in.size(0) == 0,
              "opacities must be [J, N] with N = ", N, " and J dividing I = ", I, ", got ", opacities_in.sizes());
  TORCH_CHECK(N < (int64_t(1) << 31), "at most 2^31 - 1 Gaussians per scene, got ", N);
  TORCH_CHECK(width > 0 && height > 0, "width and height must be positive, got ", width, "x", height);
  TORCH_CHECK(tile_size == 8 || tile_size == 16 || tile_size == 32, "tile_size must be 8, 16 or 32, got ", tile_size);
  check_output_size(I, width, height, 2);  // the smallest render's (1 channel + alpha), before the tile tables
  const at::Tensor means2d = means2d_in.contiguous(), conics = conics_in.contiguous();
  const at::Tensor opacities = opacities_in.contiguous(), depths = depths_in.contiguous();
  const at::Tensor radii = radii_in.contiguous();
  check_finite(means2d, "means2d");
  check_finite(conics, "conics");
  check_finite(opacities, "opacities");
  check_finite(depths, "depths");

  const int64_t tx = (width + tile_size - 1) / tile_size, ty = (height + tile_size - 1) / tile_size;
  at::Tensor counts = at::empty({I, ty, tx}, means2d.options().dtype(at::kLong));
  at::Tensor offsets = at::empty({I, ty, tx}, means2d.options().dtype(at::kLong));
  at::Tensor flat_ids;
  AT_DISPATCH_FLOATING_TYPES(dtype, "intersect_tiles", [&] {
    cpu::IntersectArgs<scalar_t> a;
    a.I = I; a.N = N; a.J = opacities.size(0);
    a.means2d = means2d.data_ptr<scalar_t>();
    a.conics = conics.data_ptr<scalar_t>();
    a.opacities = opacities.data_ptr<scalar_t>();
    a.depths = depths.data_ptr<scalar_t>();
    a.radii = radii.data_ptr<int32_t>();
    a.width = width; a.height = height; a.tile_size = tile_size;
    cpu::IntersectScratch scratch;  // the count pass's sorted rectangles, reused by the fill pass
    // The passes of the ISA level in use (isa_dispatch.h): the tile rectangles are vectorised
    // above the baseline.
    const auto& kernels = raster_kernels().of<scalar_t>();
    kernels.intersect_count(a, counts.data_ptr<int64_t>(), scratch, at_parallel_for());
    const int64_t M = cpu::exclusive_scan(counts.data_ptr<int64_t>(), offsets.data_ptr<int64_t>(), counts.numel());
    TORCH_CHECK(M < (int64_t(1) << 62), "too many tile intersections: ", M);
    flat_ids = at::empty({M}, means2d.options().dtype(at::kInt));
    kernels.intersect_fill(a, offsets.data_ptr<int64_t>(), scratch, flat_ids.data_ptr<int32_t>(), at_parallel_for());
  });
  return {offsets, flat_ids};
}

TORCH_LIBRARY_IMPL(geal_splat, CPU, m) { m.impl("intersect_tiles", &intersect_tiles); }

}  // namespace geal_splat
