// The compositing kernels for x86-64-v4 (AVX-512 F/DQ/VL/BW + FMA, 16 float lanes). Torch-free;
// see raster_kernels_unit.h. Empty off x86-64.
#if defined(__x86_64__) || defined(_M_X64)
#define GEAL_SPLAT_ISA_LEVEL 3
#define GEAL_SPLAT_KERNEL_TABLE kRasterKernelsAvx512
#define GEAL_SPLAT_KERNEL_NAME "avx512"
#define GEAL_SPLAT_KERNEL_TARGET _Pragma("GCC target(\"arch=x86-64-v4\")")
// GCC 12 reports AVX-512 intrinsics that start from _mm512_undefined_*() as reading uninitialised
// values once they are inlined (GCC bug 105593, fixed in GCC 13): some 800 false warnings per build.
#if defined(__GNUC__) && !defined(__clang__) && __GNUC__ == 12
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wuninitialized"
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#include "cpu/raster_kernels_unit.h"
#pragma GCC diagnostic pop
#else
#include "cpu/raster_kernels_unit.h"
#endif
#endif
