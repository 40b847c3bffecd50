"""geal.allocator: after keep_freed_memory(), a freed 32 MiB tensor's pages serve the next one.

Each check runs in a fresh interpreter: the setting is process-wide, and the test process's own
allocator must stay as pytest found it.
"""
import platform
import subprocess
import sys

import pytest

# Allocates, fills and frees a 32 MiB tensor 40 times and prints the minor page faults of the last
# 10 rounds. Under keep_freed_memory the heap first grows by a few blocks (posix_memalign's padding
# keeps a freed block from fitting the next request until neighbours merge), then stops faulting.
PROBE = r"""
import resource, sys, torch
if sys.argv[1] == "keep":
    from geal.allocator import keep_freed_memory
    print("applied", keep_freed_memory())
faults = []
for round in range(40):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    x = torch.empty(8, 2048, 512)
    x.fill_(1.0)
    del x
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print("faults", sum(faults[-10:]))
"""

glibc_only = pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                                reason="the mallopt settings exist in glibc only")


def _probe(mode: str, env_extra=None) -> dict:
    import os

    env = dict(os.environ, OMP_NUM_THREADS="1", **(env_extra or {}))
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, env=env,
                         check=True).stdout
    values = dict(line.split(" ", 1) for line in out.strip().splitlines())
    return {key: value.strip() for key, value in values.items()}


@glibc_only
def test_freed_pages_are_reused_after_keep_freed_memory():
    default = _probe("default")
    kept = _probe("keep")
    assert kept["applied"] == "True"
    # 10 rounds of 8192 pages each fault in afresh under glibc's defaults (an mmap per block)...
    assert int(default["faults"]) > 10 * 8192 // 2
    # ...and (almost) never once the heap keeps the freed blocks
    assert int(kept["faults"]) < 10 * 8192 // 20


@glibc_only
def test_environment_variable_turns_it_off():
    off = _probe("keep", {"GEAL_KEEP_FREED_MEMORY": "0"})
    assert off["applied"] == "False"
    assert int(off["faults"]) > 10 * 8192 // 2
