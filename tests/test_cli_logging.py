"""`clover-stsmc -v`: our loggers (clover_stsmc.*, sitl.*) at debug, numba's compiler kept at
WARNING (at debug it writes every bytecode it reads: a dry run's compile printed 143,499 lines)."""

import logging
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_verbose_compiling_on_an_empty_cache_prints_no_numba_debug(tmp_path):
    cache = tmp_path / "numba"
    cache.mkdir()
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(ROOT)}
    env.pop("CLOVER_STSMC_LOG_LEVEL", None)
    out = subprocess.run([sys.executable, "-m", "clover_stsmc", "-v", "sim", "--duration-s", "10.01",
                          "--no-figures", "--quiet"], capture_output=True, text=True, env=env, timeout=600,
                         cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert any(cache.rglob("*.nbi")), "nothing compiled: the test did not test a compile"
    lines = (out.stdout + out.stderr).splitlines()
    assert not [x for x in lines if "bytecode dump" in x or "LOAD_FAST" in x], len(lines)
    assert len(lines) < 50, (len(lines), lines[:20])


def test_verbose_raises_our_loggers_and_not_numbas():
    from clover_stsmc.cli import main

    root = logging.getLogger()
    saved = root.level, list(root.handlers), {n: logging.getLogger(n).level for n in ("clover_stsmc", "sitl",
                                                                                     "numba")}
    try:
        assert main(["-v", "map", "check", "cmit"]) == 0
        for name in ("clover_stsmc.node.flight", "clover_stsmc.cli", "sitl.mavlink_server"):
            assert logging.getLogger(name).isEnabledFor(logging.DEBUG), name
        for name in ("numba", "numba.core.byteflow", "numba.core.interpreter"):
            assert not logging.getLogger(name).isEnabledFor(logging.INFO), name
            assert logging.getLogger(name).isEnabledFor(logging.WARNING), name
        assert main(["map", "check", "cmit"]) == 0  # without -v: info, ours as before
        assert logging.getLogger("clover_stsmc.cli").isEnabledFor(logging.INFO)
        assert not logging.getLogger("clover_stsmc.cli").isEnabledFor(logging.DEBUG)
    finally:
        root.setLevel(saved[0])
        root.handlers[:] = saved[1]
        for n, lvl in saved[2].items():
            logging.getLogger(n).setLevel(lvl)
