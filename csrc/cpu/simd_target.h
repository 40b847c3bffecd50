// Which vector unit the kernel headers (lanes.h and everything built on it) compile for, and the
// namespace that keeps each unit's code apart.
//
// One build holds the kernels several times, once per x86-64 level (cpu/raster_kernels_*.cpp): a
// kernel unit says which level it is by defining GEAL_SPLAT_ISA_LEVEL before any include and
// compiles its kernels under the matching `#pragma GCC target` (raster_kernels_unit.h). The pragma
// does not set __AVX2__ / __AVX512F__ in C++ (the front end has lexed the file before it parses the
// pragma), so the level has to be stated here. Without it, the level follows the compiler's own
// flags: the portable units of the extension (baseline x86-64, or the build target elsewhere) and
// the ctest executables built with -march=x86-64-v3 / -v4.
//
// Each level's templates and inline functions live in their own inline namespace (isa_avx512,
// isa_avx2, isa_sse2, isa_generic): the same template compiled for two targets would otherwise be
// one symbol to the linker, which keeps either copy, and a portable caller could end up running the
// AVX-512 one on a CPU without it.
#pragma once

// 3: AVX-512 (F, DQ, VL, BW) + FMA, x86-64-v4: 64-byte vectors
// 2: AVX2 + FMA, x86-64-v3: 32-byte vectors
// 1: SSE2, x86-64 baseline: 16-byte vectors
// 0: no x86 (aarch64 NEON and others): 16-byte vectors through the vector extension alone
#if !defined(GEAL_SPLAT_ISA_LEVEL)
#if defined(__AVX512F__) && defined(__AVX512DQ__) && defined(__AVX512VL__) && defined(__AVX512BW__) && defined(__FMA__)
#define GEAL_SPLAT_ISA_LEVEL 3
#elif defined(__AVX2__) && defined(__FMA__)
#define GEAL_SPLAT_ISA_LEVEL 2
#elif defined(__x86_64__) || defined(_M_X64)
#define GEAL_SPLAT_ISA_LEVEL 1
#else
#define GEAL_SPLAT_ISA_LEVEL 0
#endif
#endif

#if GEAL_SPLAT_ISA_LEVEL >= 1 && !(defined(__x86_64__) || defined(_M_X64))
#error "GEAL_SPLAT_ISA_LEVEL >= 1 is an x86-64 level"
#endif

#if GEAL_SPLAT_ISA_LEVEL == 3
#define GEAL_SPLAT_ISA_NS isa_avx512
#elif GEAL_SPLAT_ISA_LEVEL == 2
#define GEAL_SPLAT_ISA_NS isa_avx2
#elif GEAL_SPLAT_ISA_LEVEL == 1
#define GEAL_SPLAT_ISA_NS isa_sse2
#else
#define GEAL_SPLAT_ISA_NS isa_generic
#endif

#if GEAL_SPLAT_ISA_LEVEL >= 1
#include <immintrin.h>
#endif
