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
// tx/tz is clamped to [-(cx/fx + kFovMargin tan), (W - cx)/fx + kFovMargin tan] with tan = W / (2 fx)
// when building the EWA Jacobian (likewise ty/tz with cy, H, fy): gsplat's rule, which is
// +-1.3 tan(half fov) when the principal point is centred (cx = W / 2).
constexpr double kFovMargin = 0.3;
// gsplat's screen radii: ceil(kRadiusSigmas * sqrt(Sigma2D diagonal)) per axis.
constexpr double kRadiusSigmas = 3.33;

}  // namespace cpu
}  // namespace geal_splat
