// Which projected (camera, Gaussian) pairs rasterization() keeps, from the projection's per-axis
// radii: the eager-mode form of rendering.py's torch ops (the same rule; torch.compile traces those).
#pragma once

#include <ATen/ATen.h>

#include <tuple>

namespace geal_splat {

// Visibility of every pair from its radii, in one pass instead of eight small torch ops (a fifth of
// the Python-side fixed cost of a render). A pair is visible when both radii are > 0 and, when
// radius_clip > 0, one of them is > radius_clip.
//
// Args:
//   radii: int32 [..., 2], per-axis pixel radii (0 where culled or off screen).
//   radius_clip: culling threshold in pixels (<= 0: none).
//
// Returns:
//   visible: bool [...]; radii with both axes 0 where not visible, int32 [..., 2]; the larger of the
//   two (what intersect_tiles takes), int32 [...]; and whether every pair is visible.
std::tuple<at::Tensor, at::Tensor, at::Tensor, bool> visible_radii(const at::Tensor& radii, double radius_clip);

}  // namespace geal_splat
