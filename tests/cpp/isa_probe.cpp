// isa_probe LEVEL PROGRAM: runs PROGRAM when this CPU has the x86-64 level of the ISA path LEVEL
// (avx2: x86-64-v3, avx512: x86-64-v4), else prints why and exits 77, which ctest reports as a
// skip. Built for the baseline target, so the probe itself runs anywhere.
#include <unistd.h>

#include <cstdio>
#include <cstring>

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: isa_probe avx2|avx512 PROGRAM [ARGS...]\n");
    return 2;
  }
  __builtin_cpu_init();
  bool runs = false;
  if (std::strcmp(argv[1], "avx2") == 0) runs = __builtin_cpu_supports("x86-64-v3");
  else if (std::strcmp(argv[1], "avx512") == 0) runs = __builtin_cpu_supports("x86-64-v4");
  else {
    std::fprintf(stderr, "isa_probe: unknown level %s\n", argv[1]);
    return 2;
  }
  if (!runs) {
    std::printf("SKIP: this CPU cannot run the %s path\n", argv[1]);
    return 77;
  }
  execv(argv[2], argv + 2);
  std::perror("isa_probe: execv");
  return 2;
}
