// Allocation of large op outputs (renders, their top-K lists and the hit log: up to hundreds of MB).
//
// Why: a fresh large buffer is mapped on first touch, and the kernel zeroes every page before the
// op writes it. For a GEAL batch (96 renders of 112 x 112 x 65 floats, 313 MB, plus a 100 MB hit
// log) that zeroing was 18-23% of a fwd+bwd call on the Zen 5 EPYC (perf: clear_page_erms under
// the forward's first writes), more than its blend. Two remedies, both for these buffers only:
//  - transparent huge pages on each block (a hint, like PyTorch's THP_MEM_ALLOC_ENABLE): one fault
//    per 2 MiB instead of 512;
//  - a pool of freed blocks: a large output freed by its last tensor keeps its pages, and the next
//    output of about its size reuses them instead of faulting in zeroed ones (what PyTorch's CUDA
//    caching allocator does for device memory). Every op that takes its outputs from here writes
//    every element, so a reused block's old contents never show.
//
// The pool holds at most max_cached bytes of freed blocks (least recently freed released first;
// GEAL_SPLAT_POOL_MB at import, 1024 by default, 0 turns the pool off) and releases all of them on
// release_cached_memory() (geal_splat.empty_cache()). A request reuses a block of its size up to a
// quarter larger, else allocates a new one.
#pragma once

#include <ATen/ATen.h>

#include <cstdint>

namespace geal_splat {

// A tensor of `sizes` with uninitialised contents, from the pool when it is at least the pool's
// minimum size (16 MiB by default) and the pool is on, else from at::empty (with the huge-page hint
// when large).
at::Tensor empty_large(at::IntArrayRef sizes, const at::TensorOptions& options);

// Frees every cached block; returns the bytes released.
int64_t release_cached_memory();

// Bytes held in freed blocks, waiting for reuse.
int64_t cached_memory_bytes();

// Sets the pool's limits (negative: unchanged) and returns the previous (min_bytes, max_cached_bytes).
// min_bytes: the smallest request served from the pool; max_cached_bytes: the most freed bytes kept
// (0 releases everything and serves every request from at::empty).
std::tuple<int64_t, int64_t> configure_memory_pool(int64_t min_bytes, int64_t max_cached_bytes);

}  // namespace geal_splat
