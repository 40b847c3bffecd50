// The compositing kernels for the x86-64 baseline (SSE2, 4 float lanes) or, off x86, for the build
// target (NEON on aarch64). Torch-free; see raster_kernels_unit.h.
#include "cpu/simd_target.h"  // the level of the default target
#define GEAL_SPLAT_KERNEL_TABLE kRasterKernelsBaseline
#define GEAL_SPLAT_KERNEL_NAME "baseline"
#include "cpu/raster_kernels_unit.h"
