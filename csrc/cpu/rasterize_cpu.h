// Front-to-back alpha compositing of any number of channels, optionally with a depth channel
// (SPEC §2): the torch-free kernel core of rasterize_to_pixels.
//   raster_args.h          inputs and their shapes
//   tile_list.h            per-Gaussian records, and one tile's Gaussians in blend order (structure of arrays)
//   tile_traversal.h       the vectorised blend of one Gaussian over a tile (shared by both passes)
//   channels.h             the per-hit channel loops
//   lanes.h / fast_exp.h   SIMD lane vectors (GCC/Clang vector extension) and a vectorisable exp
//   rasterize_forward_cpu.h / rasterize_backward_cpu.h
#pragma once

#include "cpu/rasterize_backward_cpu.h"
#include "cpu/rasterize_forward_cpu.h"
