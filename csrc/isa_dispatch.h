// Run-time choice of the compositing kernels: one table per x86-64 level is compiled into every
// build (cpu/raster_kernels.h); the one in use is the widest the CPU runs, unless the environment
// variable GEAL_SPLAT_ISA (baseline | avx2 | avx512) or set_isa() forces one.
#pragma once

#include <string>
#include <vector>

#include "cpu/parallel_for.h"
#include "cpu/raster_kernels.h"

namespace geal_splat {

// Path names compiled into this build, narrowest first ("baseline", then "avx2", "avx512" on x86-64).
std::vector<std::string> compiled_isas();
// The compiled paths this CPU (and its OS, for the vector registers' state) can run.
std::vector<std::string> available_isas();
// The widest available path.
std::string best_isa();
// Makes `name` the path in use. Throws std::invalid_argument for an unknown name and
// std::runtime_error for a path this CPU cannot run (never a SIGILL later).
void set_isa(const std::string& name);
// The path in use (chosen on first use: GEAL_SPLAT_ISA when set, else best_isa()).
std::string current_isa();
const cpu::RasterKernels& raster_kernels();

// at::parallel_for as the kernels' ParallelFor.
cpu::ParallelFor at_parallel_for();

}  // namespace geal_splat
