"""glibc malloc settings of an agent process (its memory on a small board, issue 9).

Measured on a 5-agent `swarm run` (deploy/bench/distributed.py): most of an agent's anonymous
memory is Python objects and medium-sized blocks (numpy arrays of a few hundred particles, decoded
messages) on the malloc heap. glibc keeps freed heap pages resident, and its dynamic mmap threshold
rises to the largest block ever freed (the 10x particle cloud of the global start), after which
arrays of that size land on the heap too and fragment it. Here: a fixed mmap threshold (blocks >=
1 MiB get their own mapping, returned to the OS when freed), a low trim threshold, and
`malloc_trim(0)` after start-up and every few steps (returns free pages inside the heap too; ~0.3
ms), which gives back what the global start's arrays leave free in the heap. The threshold was
64 KiB until 2026-12-21: every (N,) or (N, 3) array of the 20,000-particle global start (160-480
KiB) then was a mapping of its own, mapped, faulted in page by page and unmapped for each
temporary, and such a step cost 37-45 ms instead of 19 ms (`python -m deploy.bench.global_start
--malloc 65536|agent`, two runs each; 4 MiB 19-23 ms, glibc's own 21-23 ms); the agent's RSS
65.6-68.2 MiB at 5 agents (65.5-67.4 before), 70.3-72.0 MiB at 50 (67.1-67.9 before, another
session): the heap keeps a few MiB of the global start's blocks. And hashlib without OpenSSL:
the agent hashes only a map (map_id) and a model file (sha256), and Python's builtin sha256 gives
the same digests without mapping libcrypto (3.3 MiB). Memory only: no result changes. Cost (with
the 64 KiB threshold): the fixed thresholds made a 2000-particle filter step 2-8 % slower (0.03-0.14
ms; `bench.filter`, five A/B pairs with the same settings as environment variables), about 1 % of an
agent's CPU per step, for ~2 MiB. Not glibc (e.g. musl): nothing to tune; `available()` is False
and the agent logs that at start.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

MMAP_THRESHOLD_BYTES = 1024 * 1024
TRIM_THRESHOLD_BYTES = 128 * 1024
TRIM_EVERY_STEPS = 20
_M_TRIM_THRESHOLD = -1  # glibc malloc.h
_M_MMAP_THRESHOLD = -3


def _libc():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None
    return libc if hasattr(libc, "mallopt") and hasattr(libc, "malloc_trim") else None


_LIBC = _libc()


def available() -> bool:
    return _LIBC is not None


def tune_malloc(mmap_threshold_bytes: int = MMAP_THRESHOLD_BYTES) -> bool:
    """Fixed mmap and trim thresholds for this process (call first, before the big imports);
    `mmap_threshold_bytes`: another threshold (deploy.bench.global_start compares them)."""
    if _LIBC is None:
        return False
    ok_mmap = _LIBC.mallopt(_M_MMAP_THRESHOLD, int(mmap_threshold_bytes)) == 1
    ok_trim = _LIBC.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1
    return ok_mmap and ok_trim


def builtin_hashes() -> bool:
    """Make `hashlib` use Python's builtin hash functions (same digests) instead of OpenSSL's
    libcrypto. Call before anything imports hashlib; False if it is already loaded (then nothing
    changes)."""
    if "_hashlib" in sys.modules or "hashlib" in sys.modules:
        return False
    sys.modules["_hashlib"] = None  # `import _hashlib` now fails; hashlib falls back by design
    return True


def release_free_memory() -> None:
    """Give the heap's free pages back to the OS (malloc_trim(0))."""
    if _LIBC is not None:
        _LIBC.malloc_trim(0)
