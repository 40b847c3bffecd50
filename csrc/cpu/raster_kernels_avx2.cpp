// The compositing kernels for x86-64-v3 (AVX2 + FMA, 8 float lanes). Torch-free; see
// raster_kernels_unit.h. Empty off x86-64.
#if defined(__x86_64__) || defined(_M_X64)
#define GEAL_SPLAT_ISA_LEVEL 2
#define GEAL_SPLAT_KERNEL_TABLE kRasterKernelsAvx2
#define GEAL_SPLAT_KERNEL_NAME "avx2"
#define GEAL_SPLAT_KERNEL_TARGET _Pragma("GCC target(\"arch=x86-64-v3\")")
#include "cpu/raster_kernels_unit.h"
#endif
