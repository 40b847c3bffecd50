// The compositing kernels for x86-64-v4 (AVX-512 F/DQ/VL/BW + FMA, 16 float lanes). Torch-free;
// see raster_kernels_unit.h. Empty off x86-64.
#if defined(__x86_64__) || defined(_M_X64)
#define GEAL_SPLAT_ISA_LEVEL 3
#define GEAL_SPLAT_KERNEL_TABLE kRasterKernelsAvx512
#define GEAL_SPLAT_KERNEL_NAME "avx512"
#define GEAL_SPLAT_KERNEL_TARGET _Pragma("GCC target(\"arch=x86-64-v4\")")
#include "cpu/raster_kernels_unit.h"
#endif
