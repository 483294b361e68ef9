"""The compiled kernels spread over the machine's cores: the collision-free projection's iteration
(atp.kernels.collision.iterate) over its tracks, the clearance check (collision_kernels.min_excess) over
its trajectories, and the IK of many seeds (atp.kernels.chain.reach) over its seeds, each split into
contiguous chunks, one per thread.

Every track, trajectory and seed is computed on its own (nothing is summed across them), so the results
are the serial kernels' bit for bit, whatever the number of threads; tests check that. Measured on this
2-core machine: the iterations of the benchmark's median plans replayed back to back in 0.6x the serial
time; in plans (the kernels between Python bookkeeping) a plan's p50 10-13 % lower, alternated with the
serial kernels. Small work stays serial (MIN_SEEDS_PER_CHUNK, MIN_CONFIGS_PER_CHUNK): here the second
vCPU sometimes starts a parallel region milliseconds late (the host's scheduling), which a serial call
does not wait for.

The threading layer must be thread-safe, since the service's two lanes call these side by side:
numba's "threadsafe" choice (TBB, else OpenMP; numba's own workqueue layer aborts on concurrent
calls). `available()` says whether one loaded; when none did (no libgomp, no TBB), or with one thread
(NUMBA_NUM_THREADS=1), the functions here run the serial kernels. NUMBA_THREADING_LAYER, when set,
is left as the user set it.
"""

from __future__ import annotations

import os
import warnings

import numba
import numpy as np
from numba import njit, prange

from atp.kernels import chain as chain_kernels
from atp.kernels import collision as collision_kernels
from atp.kernels import cache as kernel_cache

# the serial kernels are compiled into these: their cache goes with those files (atp/kernels/cache.py)
kernel_cache.drop_stale(__file__, [chain_kernels.__file__, collision_kernels.__file__])

if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "threadsafe"

# Below this many seeds per thread the IK runs serially. The goal postures' 48 seeds (2 x 24): 98 against
# 195 us with the second thread awake (a parallel region less than ~2 ms before), 143 against 154 us at
# the median, 288 against 178 us at the 90th percentile when it has gone to sleep (the host schedules its
# vCPU late: the round before measured >1 ms in 7 of 184 plans). In plans (bench.avoidance_variants,
# alternated, the same plans) the per-scene time is 0.96x with 24 against 128.
MIN_SEEDS_PER_CHUNK = 24
# Below this many configurations per thread a clearance check runs serially (the goal postures' 48 single
# configurations: 44 us either way). The ranking of 10 bent trajectories on every third waypoint (170):
# with 64, on both threads; both thresholds together 0.93x per scene (alternated).
MIN_CONFIGS_PER_CHUNK = 64

_STATE: dict[str, bool] = {}


@njit(cache=True, nogil=True)
def _bounds(count, chunks):
    """Start of each of chunks contiguous chunks of count items, sizes differing by at most one ->
    (chunks + 1,)."""
    out = np.empty(chunks + 1, dtype=np.int64)
    for c in range(chunks + 1):
        out[c] = c * count // chunks
    return out


@njit(cache=True, nogil=True, parallel=True)
def _iterate(chunks, xi, w, row0, clearance, goal, pushed, limit_rows, polish, row_t, row_w, row_r, row_count,
             ori_mode, ori_target, base, sin_part, cos_part, axes, tail, frame, local, radii, members, g_start,
             g_frame, g_local, g_radius, table, bound, per_item, buffer_m, arc_half, chomp_step, chomp_max_step, lower,
             upper, target, damping, collision_damping, ebasis, egram, ekw, kwt, ramp, max_step):
    """collision_kernels.iterate of the tracks xi (B, T, D) in `chunks` contiguous chunks at once."""
    b_count = xi.shape[0]
    nxt = np.empty_like(xi)
    min_e = np.empty(b_count)
    worst = np.empty(b_count, dtype=np.int64)
    bound_e = np.empty(b_count)
    end_hit = np.empty(b_count, dtype=np.bool_)
    goal_err = np.empty(b_count)
    angle = np.empty(b_count)
    at = _bounds(b_count, chunks)
    for c in prange(chunks):
        lo, hi = at[c], at[c + 1]
        out = collision_kernels.iterate(
            xi[lo:hi], w, row0[lo:hi], clearance[lo:hi], goal[lo:hi], pushed[lo:hi], limit_rows[lo:hi], polish[lo:hi],
            row_t[lo:hi], row_w[lo:hi], row_r[lo:hi], row_count[lo:hi], ori_mode[lo:hi], ori_target[lo:hi], base,
            sin_part, cos_part, axes, tail, frame, local, radii, members, g_start, g_frame, g_local, g_radius, table,
            bound, per_item, buffer_m, arc_half, chomp_step, chomp_max_step, lower, upper, target, damping,
            collision_damping, ebasis, egram, ekw, kwt, ramp, max_step)
        nxt[lo:hi] = out[0]
        min_e[lo:hi] = out[1]
        worst[lo:hi] = out[2]
        bound_e[lo:hi] = out[3]
        end_hit[lo:hi] = out[4]
        goal_err[lo:hi] = out[5]
        angle[lo:hi] = out[6]
    return nxt, min_e, worst, bound_e, end_hit, goal_err, angle


@njit(cache=True, nogil=True, parallel=True)
def _reach(chunks, seeds, goal, target_rot, mode, lower, upper, iterations, tolerance_m, damping, base, sin_part,
           cos_part, axes, tail):
    """chain_kernels.reach of the seeds (K, D) in `chunks` contiguous chunks at once."""
    q = np.empty_like(seeds)
    ok = np.empty(seeds.shape[0], dtype=np.bool_)
    at = _bounds(seeds.shape[0], chunks)
    for c in prange(chunks):
        lo, hi = at[c], at[c + 1]
        q_c, ok_c = chain_kernels.reach(seeds[lo:hi], goal, target_rot, mode, lower, upper, iterations, tolerance_m,
                                        damping, base, sin_part, cos_part, axes, tail)
        q[lo:hi] = q_c
        ok[lo:hi] = ok_c
    return q, ok


@njit(cache=True, nogil=True, parallel=True)
def _min_excess(chunks, q, base, sin_part, cos_part, axes, frame, local, radii, members, g_start, g_frame, g_local,
                g_radius, table, bound, row0, per_item, clearance, buffer_m, arc_half, stop_below):
    """collision_kernels.min_excess of the trajectories q (B, N, D) in `chunks` contiguous chunks at once."""
    b_count = q.shape[0]
    min_e = np.empty(b_count)
    worst = np.empty(b_count, dtype=np.int64)
    bound_e = np.empty(b_count)
    at = _bounds(b_count, chunks)
    for c in prange(chunks):
        lo, hi = at[c], at[c + 1]
        out = collision_kernels.min_excess(q[lo:hi], base, sin_part, cos_part, axes, frame, local, radii, members,
                                           g_start, g_frame, g_local, g_radius, table, bound, row0[lo:hi], per_item,
                                           clearance[lo:hi], buffer_m, arc_half, stop_below)
        min_e[lo:hi] = out[0]
        worst[lo:hi] = out[1]
        bound_e[lo:hi] = out[2]
    return min_e, worst, bound_e


def threads() -> int:
    """The threads the kernels here use (1: serial)."""
    return numba.get_num_threads() if available() else 1


def available() -> bool:
    """Whether a thread-safe threading layer loaded (probed once, by running a parallel kernel)."""
    if "ok" not in _STATE:
        try:
            _probe(np.zeros(2))
            _STATE["ok"] = numba.get_num_threads() > 1
        except (ValueError, ImportError, RuntimeError) as e:      # numba: "No threading layer could be loaded"
            warnings.warn(f"atp: the compiled kernels run on one core ({e})", RuntimeWarning, stacklevel=2)
            _STATE["ok"] = False
    return _STATE["ok"]


@njit(cache=True, nogil=True, parallel=True)
def _probe(x):
    for i in prange(x.shape[0]):
        x[i] += 1.0
    return x


def iterate(*args):
    """collision_kernels.iterate (the same arguments and results), its tracks spread over the threads."""
    b_count = args[0].shape[0]
    chunks = min(threads(), b_count)
    if chunks < 2:
        return collision_kernels.iterate(*args)
    return _iterate(chunks, *args)


def min_excess(q, *args):
    """collision_kernels.min_excess (the same arguments and results), its trajectories (B, N, D) spread
    over the threads when there are at least MIN_CONFIGS_PER_CHUNK configurations a thread."""
    chunks = min(threads(), q.shape[0], (q.shape[0] * q.shape[1]) // MIN_CONFIGS_PER_CHUNK)
    if chunks < 2:
        return collision_kernels.min_excess(q, *args)
    return _min_excess(chunks, q, *args)


def reach(seeds, *args):
    """chain_kernels.reach (the same arguments and results), its seeds spread over the threads."""
    chunks = min(threads(), seeds.shape[0] // MIN_SEEDS_PER_CHUNK)
    if chunks < 2:
        return chain_kernels.reach(seeds, *args)
    return _reach(chunks, seeds, *args)


def warm_up() -> None:
    """Compile (or load from numba's cache) the clearance check's and the IK's parallel kernels for the
    argument types atp.plan.clearance.excess and atp.robot.ik.reach_batch pass; the iteration's is compiled by
    atp.plan.avoidance.warm_up's tiny avoidance (two tracks)."""
    if not available():
        return
    d = 2
    eye = np.broadcast_to(np.eye(4), (d, 4, 4)).copy()
    zero = np.zeros((d, 4, 4))
    axes = np.tile([0.0, 0.0, 1.0], (d, 1))
    for stop in (-np.inf, 0.0):
        frame = np.array([-1, 1])
        _min_excess(2, np.zeros((2, 2, d)), eye, zero, zero, axes, frame, np.zeros((2, 3)), np.full(2, 0.05),
                    np.arange(2, dtype=np.int64), np.arange(3, dtype=np.int64), frame, np.zeros((2, 3)),
                    np.full(2, 0.05), np.zeros((1, 17)), np.array([0.1]), np.zeros(2, dtype=np.int64), 1, np.zeros(2),
                    1.0, 0.5, stop)
    for mode in (0, 2):     # one compiled version for every mode (an int64)
        _reach(2, np.zeros((2 * MIN_SEEDS_PER_CHUNK, d)), np.zeros(3), np.eye(3), mode, np.full(d, -1.0), np.ones(d),
               2, 1e-6, 1e-2, eye, zero, zero, axes, np.eye(4))
