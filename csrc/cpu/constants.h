// SPEC §2 compositing constants shared by every kernel (forward and backward must agree).
#pragma once

namespace geal_splat {
namespace cpu {

// alpha = min(kAlphaMax, o * exp(-sigma)); the same clamp in forward and backward.
constexpr double kAlphaMax = 0.99;
// A Gaussian whose alpha at a pixel is below 1/255 is skipped there (and culled when o < 1/255).
constexpr double kAlphaMin = 1.0 / 255.0;
// A pixel stops *before* a Gaussian when T * (1 - alpha) < kTransmittanceMin.
constexpr double kTransmittanceMin = 1e-4;
// tx/tz and ty/tz are clamped to +-kFovClamp * tan(half fov) when building the EWA Jacobian.
constexpr double kFovClamp = 1.3;

}  // namespace cpu
}  // namespace geal_splat
