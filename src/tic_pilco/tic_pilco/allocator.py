"""glibc's allocator kept from returning the FITC training's large temporaries to the kernel.

One FITC NLML and its gradient at N = 400, M = 300 makes about twenty N x M and M x M arrays of about
1 MB each. glibc serves blocks that size with mmap, or from the heap top, which it trims back to the
kernel when more than its trim threshold is free there: either way every evaluation maps fresh pages
and faults them in. Measured (`python bench/cartpole_trials.py --time-update 10`): a FITC fit at n = 400
spent 8.8 of its 28 s of CPU in the kernel (system time), 0.01 s with the thresholds below, and took 18 s.

`keep_large_blocks()` raises glibc's mmap threshold to 32 MiB and its trim threshold to 128 MiB
(mallopt(3); the same as the environment variables MALLOC_MMAP_THRESHOLD_ and MALLOC_TRIM_THRESHOLD_).
It changes the whole process (a process that fits FITC keeps up to 128 MiB of freed heap) and only
speed, never a result, so GPDynamicsModel calls it before its first FITC training; the hand's full
GP (N <= 1000) never does. Set TIC_PILCO_MALLOC=default to leave the allocator as it is.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

_M_TRIM_THRESHOLD = -1      # mallopt parameters, glibc's malloc.h
_M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
TRIM_THRESHOLD_BYTES = 128 * 1024 * 1024

_done = {"applied": None}


def keep_large_blocks() -> bool:
    """Set the thresholds once per process; True if glibc took them (False: not glibc, or opted out)."""
    if _done["applied"] is not None:
        return _done["applied"]
    applied = False
    if os.environ.get("TIC_PILCO_MALLOC", "").strip().lower() != "default":
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            mallopt = libc.mallopt
        except (OSError, AttributeError):      # musl, macOS: no mallopt; nothing to tune
            mallopt = None
        if mallopt is not None:
            mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
            mallopt.restype = ctypes.c_int
            applied = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and \
                bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
    _done["applied"] = applied
    return applied
