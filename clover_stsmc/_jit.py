"""numba shim: compiled when numba is importable, plain Python otherwise.

The hot paths (one control step on the Pi, thousands of simulated vehicles in a
batch) share one implementation written as loops over arrays of shape (N, ...).
numba compiles them; without it (or with NUMBA_DISABLE_JIT=1) the same source
runs as ordinary Python, slower and equal to rounding (a campaign flight agrees to
1e-15 after 2 s; the sliding-mode loop then amplifies the last bits, 0.15 % by 6 s).
"""

from __future__ import annotations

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

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only where numba is missing

    def njit(*args, **kwargs):
        if args and callable(args[0]):
            return args[0]
        return lambda f: f

    HAVE_NUMBA = False
