// A parallel loop passed to the ISA kernel units as a plain function pointer: the kernels are
// compiled once per x86-64 level without torch, and the op drivers hand them at::parallel_for.
#pragma once

#include <cstdint>

namespace geal_splat {
namespace cpu {

// pf(n, grain, body) runs body(begin, end) over chunks of [0, n) of at least `grain` items (fewer
// for the last), possibly on several threads; body must be callable concurrently.
struct ParallelFor {
  using Body = void (*)(const void* body, int64_t begin, int64_t end);
  using Runner = void (*)(int64_t n, int64_t grain, Body call, const void* body);
  Runner runner = nullptr;

  template <typename F>
  void operator()(int64_t n, int64_t grain, const F& body) const {
    if (n <= 0) return;
    runner(n, grain, [](const void* f, int64_t begin, int64_t end) { (*static_cast<const F*>(f))(begin, end); }, &body);
  }
};

}  // namespace cpu
}  // namespace geal_splat
