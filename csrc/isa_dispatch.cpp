// Run-time ISA dispatch of the compositing kernels (see isa_dispatch.h).
#include "isa_dispatch.h"

#include <ATen/Parallel.h>

#include <atomic>
#include <cstdlib>
#include <mutex>
#include <stdexcept>

namespace geal_splat {
namespace {

struct Path {
  const char* name;
  const cpu::RasterKernels* kernels;
  bool (*cpu_runs)();
};

#if defined(__x86_64__) || defined(_M_X64)
// libgcc's CPU model also checks XCR0, i.e. that the OS saves the ymm / zmm state. The x86-64
// levels include what GCC may emit at that level besides the vector unit (BMI2, LZCNT, MOVBE, ...).
bool runs_v3() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("x86-64-v3");
}
bool runs_v4() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("x86-64-v4");
}
#endif
bool always() { return true; }

const std::vector<Path>& paths() {
  static const std::vector<Path> p = {
      {"baseline", &cpu::kRasterKernelsBaseline, &always},
#if defined(__x86_64__) || defined(_M_X64)
      {"avx2", &cpu::kRasterKernelsAvx2, &runs_v3},
      {"avx512", &cpu::kRasterKernelsAvx512, &runs_v4},
#endif
  };
  return p;
}

std::string joined(const std::vector<std::string>& names) {
  std::string s;
  for (const auto& n : names) s += (s.empty() ? "" : ", ") + n;
  return s;
}

std::atomic<const cpu::RasterKernels*> g_active{nullptr};
std::mutex g_init;

const cpu::RasterKernels& find(const std::string& name) {
  for (const Path& p : paths()) {
    if (name != p.name) continue;
    if (!p.cpu_runs())
      throw std::runtime_error("geal_splat: the " + name + " kernels need a CPU this one is not (it runs: " +
                               joined(available_isas()) + ")");
    return *p.kernels;
  }
  throw std::invalid_argument("geal_splat: unknown ISA path '" + name + "' (this build has: " + joined(compiled_isas()) +
                              ")");
}

}  // namespace

std::vector<std::string> compiled_isas() {
  std::vector<std::string> names;
  for (const Path& p : paths()) names.push_back(p.name);
  return names;
}

std::vector<std::string> available_isas() {
  std::vector<std::string> names;
  for (const Path& p : paths())
    if (p.cpu_runs()) names.push_back(p.name);
  return names;
}

std::string best_isa() { return available_isas().back(); }

void set_isa(const std::string& name) {
  const cpu::RasterKernels& k = find(name);
  std::lock_guard<std::mutex> lock(g_init);
  g_active.store(&k);
}

const cpu::RasterKernels& raster_kernels() {
  if (const cpu::RasterKernels* k = g_active.load()) return *k;
  std::lock_guard<std::mutex> lock(g_init);
  if (!g_active.load()) {
    const char* env = std::getenv("GEAL_SPLAT_ISA");
    g_active.store(&find(env && *env ? std::string(env) : best_isa()));
  }
  return *g_active.load();
}

std::string current_isa() { return raster_kernels().name; }

cpu::ParallelFor at_parallel_for() {
  cpu::ParallelFor pf;
  pf.runner = [](int64_t n, int64_t grain, cpu::ParallelFor::Body call, const void* body) {
    at::parallel_for(0, n, grain, [&](int64_t begin, int64_t end) { call(body, begin, end); });
  };
  return pf;
}

}  // namespace geal_splat
