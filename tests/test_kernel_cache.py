"""atp.kernels.cache: a kernel that compiles in another module's kernel gets recompiled when that module
changes (numba alone keeps serving the old code)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from atp.kernels.cache import drop_stale

ROOT = Path(__file__).resolve().parents[1]


def _touch(path: Path, mtime: float) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"x")
    os.utime(path, (mtime, mtime))
    return path


def test_drop_stale_removes_only_the_module_entries_older_than_a_dependency(tmp_path):
    now = time.time()
    module = _touch(tmp_path / "caller.py", now - 100)
    dep = _touch(tmp_path / "dep.py", now - 10)
    cache = tmp_path / "__pycache__"
    stale = [_touch(cache / "caller.g-12.py311.nbi", now - 50), _touch(cache / "caller.g-12.py311.1.nbc", now - 50),
             _touch(cache / "caller.g-12.py311.2.nbc", now - 50)]
    fresh = [_touch(cache / "caller.h-30.py311.nbi", now - 5), _touch(cache / "caller.h-30.py311.1.nbc", now - 5)]
    other = [_touch(cache / "dep.f-3.py311.nbi", now - 50), _touch(cache / "dep.f-3.py311.1.nbc", now - 50)]

    removed = drop_stale(str(module), [str(dep)])

    assert sorted(removed) == sorted(stale)
    assert not any(p.exists() for p in stale)
    assert all(p.exists() for p in fresh + other)
    assert drop_stale(str(module), [str(dep)]) == []                  # nothing left to drop
    assert drop_stale(str(module), [str(tmp_path / "missing.py")]) == []


_DEP = """
from numba import njit

@njit(cache=True)
def f(x):
    return x + {add}
"""

_CALLER = """
from numba import njit
import dep
{guard}

@njit(cache=True)
def g(x):
    return dep.f(x) * 2
"""


def _run(folder: Path) -> int:
    out = subprocess.run([sys.executable, "-c", "import caller; print(caller.g(1))"], cwd=folder, check=True,
                         capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": f"{folder}{os.pathsep}{ROOT}"})
    return int(out.stdout.strip())


def _package(folder: Path, guard: str) -> None:
    folder.mkdir()
    (folder / "dep.py").write_text(_DEP.format(add=1))
    (folder / "caller.py").write_text(_CALLER.format(guard=guard))


def _change_dep(folder: Path) -> None:
    earlier = time.time() - 10                  # the cache written so far: older than the edit
    for path in (folder / "__pycache__").iterdir():
        os.utime(path, (earlier, earlier))
    (folder / "dep.py").write_text(_DEP.format(add=2))


def test_a_kernel_that_calls_a_changed_kernel_of_another_module_is_recompiled(tmp_path):
    """g(1) = 2 f(1): 4 with f(x) = x + 1, 6 once dep.py says x + 2. Without the guard numba serves the
    cached g, with the old f compiled in (4): the reason atp/kernels/cache.py exists."""
    plain, guarded = tmp_path / "plain", tmp_path / "guarded"
    _package(plain, guard="")
    _package(guarded, guard="from atp.kernels.cache import drop_stale\ndrop_stale(__file__, [dep.__file__])")
    assert _run(plain) == 4 and _run(guarded) == 4                     # compiled and cached
    assert list((guarded / "__pycache__").glob("caller.g-*.nbi"))
    _change_dep(plain)
    _change_dep(guarded)
    assert _run(plain) == 4                      # numba alone (0.68): stale; if this fails, numba learnt it
    assert _run(guarded) == 6
    index = next((guarded / "__pycache__").glob("caller.g-*.nbi"))
    saved = index.stat().st_mtime
    assert _run(guarded) == 6                                          # from the cache written again:
    assert index.stat().st_mtime == saved                              # kept, not dropped and rewritten
