#include "visibility.h"

#include <algorithm>

namespace geal_splat {

std::tuple<at::Tensor, at::Tensor, at::Tensor, bool> visible_radii(const at::Tensor& radii, double radius_clip) {
  TORCH_CHECK(radii.device().is_cpu(), "radii must be a CPU tensor, got ", radii.device());
  TORCH_CHECK(radii.scalar_type() == at::kInt, "radii must be int32, got ", radii.scalar_type());
  TORCH_CHECK(radii.dim() >= 1 && radii.size(-1) == 2, "radii must have shape [..., 2], got ", radii.sizes());
  const at::Tensor r = radii.contiguous();
  const auto pair_shape = r.sizes().slice(0, r.dim() - 1);
  at::Tensor visible = at::empty(pair_shape, r.options().dtype(at::kBool));
  at::Tensor masked = at::empty_like(r);
  at::Tensor largest = at::empty(pair_shape, r.options());
  const int32_t* src = r.const_data_ptr<int32_t>();
  bool* vis = visible.mutable_data_ptr<bool>();
  int32_t* dst = masked.mutable_data_ptr<int32_t>();
  int32_t* big = largest.mutable_data_ptr<int32_t>();
  const int64_t n = visible.numel();
  bool all = true;
  for (int64_t i = 0; i < n; ++i) {
    const int32_t rx = src[2 * i], ry = src[2 * i + 1];
    bool keep = rx > 0 && ry > 0;
    if (radius_clip > 0) keep = keep && (double(rx) > radius_clip || double(ry) > radius_clip);
    vis[i] = keep;
    dst[2 * i] = keep ? rx : 0;
    dst[2 * i + 1] = keep ? ry : 0;
    big[i] = keep ? std::max(rx, ry) : 0;
    all = all && keep;
  }
  return {visible, masked, largest, all};
}

}  // namespace geal_splat
