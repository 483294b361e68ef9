"""Compile the numba kernels into their on-disk cache ahead of any use: `python -m atp.warm_kernels`.

The install step (`make venv`) runs this once, so that a first service start, test or benchmark after
an install loads the kernels (~0.3 s) instead of compiling them (~45 s on this 2-core machine, the kernels
over the threads being most of it). The kernels' versions depend on the argument types only, not on the
arm, so the built-in lwr4's warm-up (atp.plan.avoidance.warm_up) serves every robot. numba recompiles by
itself whenever a kernel's own source file changes; atp/kernels/cache.py drops the cache of kernels that
compile in another module's kernels when that module's file changes.
"""

from __future__ import annotations

import sys
import time

from atp.plan import avoidance
from atp.robot.kinematics import get_robot


def main() -> int:
    t0 = time.perf_counter()
    avoidance.warm_up(get_robot("lwr4"))
    print(f"atp: compiled kernels cached in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
