"""numba shim: compiled when numba is importable, plain Python otherwise.

The hot paths (one control step on the Pi, thousands of simulated vehicles in a
batch) share one implementation written as loops over arrays of shape (N, ...).
numba compiles them; without it (or with NUMBA_DISABLE_JIT=1) the same source
runs as ordinary Python, slower and equal to rounding (a campaign flight agrees to
1e-15 after 2 s; the sliding-mode loop then amplifies the last bits, 0.15 % by 6 s).
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

CACHE_VERSIONS_KEPT = 8  # ~2.5 MB each; a developer's CI clones each make one


def source_key(roots=None) -> str:
    """A digest of the source files that hold kernels (path, size, time stamp), in both packages.
    Only those: an edit to the CLI or a test then costs no recompilation."""
    here = Path(__file__).resolve().parent
    h = hashlib.sha1()
    for root in roots or (here, here.parent / "sitl"):
        for p in sorted(root.rglob("*.py")):
            st = p.stat()
            if b"njit" in p.read_bytes():
                h.update(f"{p}:{st.st_size}:{st.st_mtime_ns};".encode())
    return h.hexdigest()[:16]


def _use_source_keyed_cache():
    # numba keys a cached kernel by its own file's time stamp only, so after an edit to a kernel
    # another file calls (the inner loop from the physics), an editable install ran the old code.
    # One cache folder per state of the sources cannot go stale; the newest few are kept.
    import numba

    if os.environ.get("NUMBA_CACHE_DIR"):
        return  # the user's choice (the fresh-install test sets an empty one)
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "clover-stsmc" / "numba"
    folder = base / source_key()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        os.utime(folder)  # the pruning below keeps the most recently used
    except OSError:
        return
    if not os.access(folder, os.W_OK):
        return  # a read-only home: numba's default, beside the sources
    numba.config.CACHE_DIR = str(folder)
    try:
        old = sorted((d for d in base.iterdir() if d.is_dir()), key=lambda d: d.stat().st_mtime, reverse=True)
        for d in old[CACHE_VERSIONS_KEPT:]:
            shutil.rmtree(d, ignore_errors=True)
    except OSError:
        pass


try:
    import llvmlite.binding as _llvm
    from numba import njit as _numba_njit

    # The physics' structure-of-arrays kernels read and write some 30 rows in one loop; LLVM's
    # loop vectorizer gives up on that many possible overlaps by default ("too many memory
    # checks") and runs them one vehicle at a time. With the runtime overlap checks allowed it
    # runs 8 vehicles per instruction: the 6-DOF step is 4x faster. Only a cost threshold.
    _llvm.set_option("", "--runtime-memory-check-threshold=512")
    _llvm.set_option("", "--vectorize-memory-check-threshold=512")

    def njit(*args, **kwargs):
        kwargs.setdefault("cache", True)
        kwargs.setdefault("nogil", True)
        # A division by zero gives inf/nan (and the callers' finiteness checks catch it) instead
        # of a Python exception: the check per division was 10 % of the physics' time. No
        # fastmath: it bought nothing once the loops were vectorized, and it would part the
        # compiled results from the plain-Python ones.
        kwargs.setdefault("error_model", "numpy")
        if args and callable(args[0]):
            return _numba_njit(**kwargs)(args[0])
        return _numba_njit(*args, **kwargs)

    _use_source_keyed_cache()
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only where numba is missing

    def njit(*args, **kwargs):
        if args and callable(args[0]):
            return args[0]
        return lambda f: f

    HAVE_NUMBA = False
