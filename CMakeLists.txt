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
add_executable(test_kernels tests/cpp/test_kernels.cpp)
target_link_libraries(test_kernels PRIVATE geal_splat_core)
target_compile_options(test_kernels PRIVATE -Wall -Wextra -Wno-psabi -fopenmp-simd)
add_test(NAME kernels COMMAND test_kernels)

# The same tests built for this machine's vector unit, as setup.py builds the extension: with
# -march=native the SIMD paths (AVX-512 compress-store compaction, reduce-add) replace the portable
# ones, and both must pass.
include(CheckCXXCompilerFlag)
check_cxx_compiler_flag(-march=native GEAL_SPLAT_HAS_MARCH_NATIVE)
if(GEAL_SPLAT_HAS_MARCH_NATIVE)
  add_executable(test_kernels_native tests/cpp/test_kernels.cpp)
  target_link_libraries(test_kernels_native PRIVATE geal_splat_core)
  # -Wno-maybe-uninitialized: GCC 12's own AVX-512 extract intrinsics (_mm512_extractf64x4_pd) trip it.
  target_compile_options(test_kernels_native PRIVATE -Wall -Wextra -Wno-maybe-uninitialized -fopenmp-simd -march=native)
  add_test(NAME kernels_native COMMAND test_kernels_native)
endif()
