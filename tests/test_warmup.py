"""`clover-stsmc warm-up` compiles what `fly --sitl` needs, the node's kernels and those of the
simulator it starts, so a dry run after it compiles nothing; and the warm-up has its own module,
imported by the CLI, the selfcheck and the scripting API, none of which imports another for it."""

import ast
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "clover_stsmc"


def _imports(path: Path) -> set:
    """Every module a file imports, relative ones resolved within the package."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = "clover_stsmc." if node.level else ""
            mod = base + (node.module or "")
            out.add(mod)
            out.update(f"{mod}.{a.name}".replace("..", ".") for a in node.names)
    return out


def test_the_warm_up_has_its_own_module_and_no_import_circle():
    for name in ("selfcheck", "api", "warmup"):
        imported = _imports(PKG / f"{name}.py")
        assert not {m for m in imported if m == "clover_stsmc.cli" or m.startswith("clover_stsmc.cli.")}, name
        if name != "warmup":
            assert "clover_stsmc.warmup" in imported, name
    assert not {m for m in _imports(PKG / "warmup.py") if m.split(".")[-1] in ("selfcheck", "api")}


def _cache_files(cache: Path) -> dict:
    """numba's index (.nbi, rewritten when a kernel gains a version) and compiled (.nbc) files."""
    return {p.relative_to(cache).as_posix(): p.stat().st_mtime_ns for p in cache.rglob("*")
            if p.suffix in (".nbi", ".nbc")}


def test_a_dry_run_after_the_warm_up_compiles_no_kernel(tmp_path):
    cache = tmp_path / "numba"
    cache.mkdir()
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(ROOT)}
    env.pop("CLOVER_STSMC_LOG_LEVEL", None)
    cli = [sys.executable, "-m", "clover_stsmc"]
    warm = subprocess.run(cli + ["warm-up"], capture_output=True, text=True, env=env, timeout=900, cwd=tmp_path)
    assert warm.returncode == 0, warm.stderr[-2000:]
    assert "compiled" in warm.stdout, warm.stdout
    assert "compiling the flight kernels" in warm.stderr  # said while it compiles ...
    assert "warm-up` does it ahead" not in warm.stdout + warm.stderr  # ... without pointing at itself
    before = _cache_files(cache)
    assert before
    # The dry run a Clover owner flies first, camera and all; -v: the node's kernel line at debug.
    fly = subprocess.run(cli + ["-v", "fly", "--sitl", "--pose", "aruco", "--map", "cmit", "--trajectory", "hover",
                                "--duration-s", "1", "--quiet", "--log", str(tmp_path / "f.csv")],
                         capture_output=True, text=True, env=env, timeout=600, cwd=tmp_path)
    after = _cache_files(cache)
    new = sorted(k for k in after if k not in before)
    rewritten = sorted(k for k in before if after.get(k) != before[k])
    assert new == [] and rewritten == [], (new, rewritten)  # neither the node nor its simulator compiled
    assert "(0 compiled," in fly.stderr, fly.stderr[-2000:]
    assert "compiling the flight kernels" not in fly.stderr
    assert fly.returncode == 0, fly.stdout[-2000:] + fly.stderr[-2000:]
