"""numba's cache lives in one folder per state of the sources, so an edit never runs stale code."""

import os
import subprocess
import sys
import time

from clover_stsmc._jit import CACHE_VERSIONS_KEPT, source_key


def test_the_cache_key_changes_with_any_kernel_file_and_only_those(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "a.py").write_text("from x import njit\n")
    (pkg / "sub" / "b.py").write_text("from x import njit\ny = 2\n")
    (pkg / "cli.py").write_text("z = 1\n")
    k0 = source_key([pkg])
    assert source_key([pkg]) == k0
    (pkg / "cli.py").write_text("z = 22\n")  # no kernel in it: nothing to recompile
    assert source_key([pkg]) == k0
    (pkg / "sub" / "b.py").write_text("from x import njit\ny = 3\n")  # a kernel another file calls, edited
    os.utime(pkg / "sub" / "b.py", ns=(time.time_ns() + 10**9,) * 2)
    k1 = source_key([pkg])
    (pkg / "c.py").write_text("@njit\ndef f(): pass\n")
    assert len({k0, k1, source_key([pkg])}) == 3


def test_kernels_cache_under_the_key_and_old_folders_are_pruned(tmp_path):
    base = tmp_path / "clover-stsmc" / "numba"
    n_old = CACHE_VERSIONS_KEPT + 2
    for k in range(n_old):
        (base / f"old{k}").mkdir(parents=True)
        os.utime(base / f"old{k}", (1e9 + k, 1e9 + k))
    env = {key: v for key, v in os.environ.items() if key != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    code = ("import numba, clover_stsmc._jit as j\n"
            "from clover_stsmc._jit import njit\n"
            "@njit\n"
            "def f(x):\n"
            "    return x + 1\n"
            "assert f(1) == 2\n"
            "print(numba.config.CACHE_DIR)\n")
    script = tmp_path / "kernel.py"
    script.write_text(code)
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    folder = out.stdout.strip().splitlines()[-1]
    assert folder == str(base / source_key())
    assert any(p.suffix == ".nbi" for p in (base / source_key()).rglob("*"))  # the kernel is cached there
    kept = sorted(p.name for p in base.iterdir())
    newest_old = [f"old{k}" for k in range(n_old - CACHE_VERSIONS_KEPT + 1, n_old)]
    assert kept == sorted([source_key(), *newest_old])  # the newest CACHE_VERSIONS_KEPT
