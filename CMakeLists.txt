# Builds geal_splat's torch-free kernel core (csrc/cpu/*.h, header-only templates) into C++ test
# executables registered with ctest. The Python extension itself is built by setup.py.
#   cmake -S . -B build/ctest -DGEAL_SPLAT_SANITIZE=ON && cmake --build build/ctest && ctest --test-dir build/ctest
cmake_minimum_required(VERSION 3.18)
project(geal_splat_kernels LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()

option(GEAL_SPLAT_SANITIZE "Build the kernel tests with -fsanitize=address,undefined" OFF)

find_package(Threads REQUIRED)

add_library(geal_splat_core INTERFACE)
target_include_directories(geal_splat_core INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/csrc)
target_link_libraries(geal_splat_core INTERFACE Threads::Threads)

if(GEAL_SPLAT_SANITIZE)
  target_compile_options(geal_splat_core INTERFACE -fsanitize=address,undefined -fno-omit-frame-pointer
                                                   -fno-sanitize-recover=undefined)
  target_link_options(geal_splat_core INTERFACE -fsanitize=address,undefined)
endif()

enable_testing()
# The x86-64 baseline (SSE2) path, or the build target's elsewhere.
add_executable(test_kernels tests/cpp/test_kernels.cpp)
target_link_libraries(test_kernels PRIVATE geal_splat_core)
target_compile_options(test_kernels PRIVATE -Wall -Wextra -Wno-psabi -fopenmp-simd)
add_test(NAME kernels COMMAND test_kernels)

# The portable form of lanes.h (no intrinsics: what aarch64 builds, NEON through the vector
# extension alone), forced on any machine.
add_executable(test_kernels_generic tests/cpp/test_kernels.cpp)
target_link_libraries(test_kernels_generic PRIVATE geal_splat_core)
target_compile_definitions(test_kernels_generic PRIVATE GEAL_SPLAT_ISA_LEVEL=0)
target_compile_options(test_kernels_generic PRIVATE -Wall -Wextra -Wno-psabi -fopenmp-simd)
add_test(NAME kernels_generic COMMAND test_kernels_generic)

# The same tests once per x86-64 level of the extension's kernel units: the lane width and the
# intrinsics of lanes.h follow the compiler's target (cpu/simd_target.h), so -march=x86-64-v3 / -v4
# build the AVX2 and AVX-512 paths (SSE2 above). Each runs through isa_probe, which exits 77 (ctest:
# skipped, with the reason printed) on a CPU without that level instead of dying of SIGILL.
if(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64")
  add_executable(isa_probe tests/cpp/isa_probe.cpp)
  foreach(level avx2 avx512)
    if(level STREQUAL "avx2")
      set(march x86-64-v3)
    else()
      set(march x86-64-v4)
    endif()
    add_executable(test_kernels_${level} tests/cpp/test_kernels.cpp)
    target_link_libraries(test_kernels_${level} PRIVATE geal_splat_core)
    # -Wno-(maybe-)uninitialized: GCC 12's own AVX-512 intrinsics (_mm512_extractf64x4_pd, the
    # gathers) pass an undefined vector that trips them.
    target_compile_options(test_kernels_${level} PRIVATE -Wall -Wextra -Wno-psabi -Wno-maybe-uninitialized
                                                         -Wno-uninitialized -fopenmp-simd -march=${march})
    add_test(NAME kernels_${level} COMMAND isa_probe ${level} $<TARGET_FILE:test_kernels_${level}>)
    set_tests_properties(kernels_${level} PROPERTIES SKIP_RETURN_CODE 77)
  endforeach()
endif()
