"""Keeps numba's on-disk cache of the compiled kernels from going stale across modules.

numba (`cache=True`) keys a kernel's cached machine code on the source file that defines it (its
modification time and size). A kernel that calls a kernel of another module has that callee compiled
into it, so when only the callee's file changes, the caller's cache still matches its own file and numba
loads the old code. Seen here: after an edit of atp/kernels/collision.py, atp/kernels/parallel.py's
threaded iteration still ran the old collision kernels and disagreed with the serial ones (the test of
their bit-for-bit agreement failed until the cache was cleared). Each kernel module therefore calls
`drop_stale` at import, before numba looks at its cache, naming the kernel modules whose code it compiles in.

I/O only: file times and removals in the module's `__pycache__` (numba's default place, next to the
source); a cache elsewhere (NUMBA_CACHE_DIR, or a read-only install, which numba redirects to a user
directory) is left to numba.
"""

from __future__ import annotations

import os
from pathlib import Path


def drop_stale(module_file: str, depends_on: list[str]) -> list[Path]:
    """Remove the cached kernels of module_file (its `__pycache__/<stem>.*.nbi` index files and their
    `.nbc` code files) that are older than any of the source files depends_on -> the removed paths.

    A removed entry is compiled again on the kernel's first call (and saved again). Missing files, and
    files another process removes at the same time, are not errors."""
    source = Path(module_file)
    cache = source.parent / "__pycache__"
    try:
        newest = max(Path(d).stat().st_mtime for d in depends_on)
    except (OSError, ValueError):
        return []
    removed: list[Path] = []
    for index in sorted(cache.glob(f"{source.stem}.*.nbi")):
        try:
            if index.stat().st_mtime >= newest:
                continue
        except OSError:
            continue
        prefix = index.name[: -len(".nbi")]
        for path in [index, *sorted(cache.glob(f"{prefix}.*.nbc"))]:
            try:
                os.remove(path)
                removed.append(path)
            except OSError:
                pass
    return removed
