#!/usr/bin/env bash
# Builds the torch-free kernel tests under AddressSanitizer + UBSan in build/ctest and runs ctest.
set -euo pipefail
cd "$(dirname "$0")/../.."
cmake -S . -B build/ctest -DGEAL_SPLAT_SANITIZE=ON -DCMAKE_BUILD_TYPE=RelWithDebInfo >/dev/null
cmake --build build/ctest -j 2
ctest --test-dir build/ctest --output-on-failure
