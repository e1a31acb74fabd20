"""Running the layers of one analysis in several processes: plan the parts, fork, collect.

The first pass over the layers is a stream whose only state between layers is the previous
layer (its labels, its band, its air), so the stack can be cut into contiguous parts that
are analysed independently, each part starting from the layer (or two) below it, and joined
afterwards (pipeline._merge_passes). Threads would not help: the per-layer work is mostly
short numpy calls under the GIL (a prefetching thread made the dragon slower). Processes are
forked, not spawned: a child starts with the model and the imports already in memory
(copy-on-write), where a fresh interpreter pays ~0.5 s of imports before its first layer.

Forking is only safe from a process with one thread (another thread may hold a lock the
child would then wait on forever), so `usable_workers` says 1 elsewhere; the CLI and the
daemon's analysis worker are single-threaded processes.
"""

from __future__ import annotations

import mmap
import os
import pickle
import select
import signal
import struct
import threading
from typing import Callable, Sequence

import numpy as np

__all__ = ["plan_parts", "usable_workers", "limit_workers", "choose_workers", "run_forked", "die_with_parent", "pack_ragged", "unpack_ragged", "MAX_WORKERS"]

MAX_WORKERS = 4  # a Raspberry Pi 4/5 has four cores; beyond that the merge and the fork dominate
_COUNTER = struct.Struct("q")
_PARENT_SHARE = 0.94


_limit: int | None = None  # this process's share of the cores (limit_workers), None: all of them


def limit_workers(n: int | None) -> None:
    """Let the analyses of this process use at most `n` processes (None: no limit beyond the
    cores). The daemon's analysis worker sets its share of the cores before each job."""
    global _limit
    _limit = None if n is None else max(1, int(n))


def usable_workers(requested: int | None) -> int:
    """How many processes an analysis may use: `requested` (None: one per core, at most
    MAX_WORKERS), or 1 where forking is not possible or not safe (no os.fork, or other threads
    running in this process); never more than limit_workers allows."""
    if requested is not None and requested < 1:
        raise ValueError(f"workers must be at least 1, got {requested}")
    if not hasattr(os, "fork") or threading.active_count() > 1:
        return 1
    if requested is None:
        try:
            cores = len(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            cores = os.cpu_count() or 1
        return max(1, min(cores, MAX_WORKERS, _limit or cores))
    return min(int(requested), _limit or int(requested))


# A split forks a process per part and merges the parts' graphs: some 20 ms, which a small job
# never earns back. What a part saves is its share of building a mesh's sampling and
# containment (grows with the triangles) and of the layer stream (grows with the crops' cells).
# Measured on the dragon (benchmarks/bench_analysis.py): the mesh at the paper's 31 layers
# (871k faces) 0.50 -> 0.26 s, the raw vertices there (437k points, 31 layers of 90 x 45
# cells) 0.075 -> 0.098 s, so a job without many triangles is split only for a grid of many cells.
MIN_FACES = 100_000
MIN_CELL_LAYERS = 5_000_000  # nx * ny * layers
MIN_LAYERS = 16


def choose_workers(requested: int | None, grid, faces: int = 0) -> int:
    """Processes for a job on `grid` (a LayerGrid) with `faces` mesh triangles (0: no mesh).

    `requested` as given (1 where forking is unsafe, see usable_workers); None: one per core
    for a job of at least MIN_LAYERS layers with MIN_FACES triangles or MIN_CELL_LAYERS
    cells x layers, else 1.
    """
    n = usable_workers(requested)
    if requested is None:
        big = faces >= MIN_FACES or grid.nx * grid.ny * grid.n_layers >= MIN_CELL_LAYERS
        if grid.n_layers < MIN_LAYERS or not big:
            return 1
    return n


def plan_parts(weights: np.ndarray, n_parts: int, min_layers: int = 8, seed: int = 0) -> list[tuple[int, int]]:
    """Cut layers 0..L-1 into at most n_parts contiguous [first, stop) runs of about equal weight.

    Parameters
    ----------
    weights : ndarray, shape (L,) float
        Relative cost of each layer (>= 0).
    n_parts : int
    min_layers : int
        No part is shorter than this (fewer parts instead): each part but the first
        recomputes the layer(s) below it, and a process costs a fork and a merge.
    seed : int
        Layers below its first that each part but the first recomputes: counted in its cost
        as that many layers of mean weight (at the paper's 31 layers of 3.3 mm, one seed
        layer is 3 % of the dragon).

    Returns
    -------
    list of (first, stop)
        Covering 0..L-1 in order, without gaps.

    Examples
    --------
    >>> plan_parts(np.array([1, 1, 1, 1, 1, 1, 6.0]), 2, min_layers=1)
    [(0, 6), (6, 7)]
    """
    n_layers = len(weights)
    n_parts = max(1, min(int(n_parts), n_layers // max(min_layers, 1)))
    if n_parts == 1:
        return [(0, n_layers)]
    w = np.maximum(np.asarray(weights, dtype=np.float64), 0.0)
    cumulative = np.cumsum(w)
    total = float(cumulative[-1])
    if total <= 0:
        cumulative, total = np.arange(1, n_layers + 1, dtype=np.float64), float(n_layers)
    # Part k ends where the running weight comes nearest k / n of the total: cutting before
    # layer c leaves cumulative[c - 1] below; c is the first layer reaching the target or the next.
    # The first part is this process's own, which also forks, collects and merges the others:
    # it gets _PARENT_SHARE of an equal share (measured on the dragon: the parent's part ended
    # ~0.1 s after the child's with equal weights).
    seeds = seed * total / n_layers  # what each later part's seed layers cost it
    first = _PARENT_SHARE * (total + (n_parts - 1) * seeds) / n_parts  # this process's part
    rest = (total + (n_parts - 1) * seeds - first) / (n_parts - 1) - seeds  # each other's own layers
    targets = first + np.arange(n_parts - 1) * rest
    reach = np.searchsorted(cumulative, targets, side="left")  # first layer whose running weight >= target
    below = np.where(reach > 0, cumulative[np.maximum(reach - 1, 0)], 0.0)  # weight below a cut at `reach`
    cuts = np.where(targets - below <= cumulative[reach] - targets, reach, reach + 1)
    bounds = [0]
    for c in cuts.tolist():
        c = max(c, bounds[-1] + min_layers)
        if c <= n_layers - min_layers:  # else the last part would be too short: one part fewer
            bounds.append(c)
    bounds.append(n_layers)
    return [(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def run_forked(work: Callable[[int, Callable[[], None]], object], n_tasks: int,
               progress: Callable[[int], None] | None = None) -> list:
    """work(k, tick) for k in 0..n_tasks-1: task 0 in this process, the others in forked children.

    Parameters
    ----------
    work : callable
        ``work(k, tick) -> result``; the result must pickle. ``tick()`` counts one unit of
        progress (a layer done).
    progress : callable or None
        ``progress(units_done_by_all)``, called from this process only: after each of its own
        ticks and while it waits for the children.

    Returns
    -------
    list
        The results in task order. A child's exception is raised here (the same exception,
        when it pickles). A child that dies without answering (killed: out of memory, a
        signal) has its task run again in this process, so the answer never depends on it.

    Notes
    -----
    Each child writes one pickle to its own pipe and ends with os._exit (no atexit handlers,
    no buffers of the parent flushed twice). On Linux a child asks the kernel to kill it when
    this process dies (PR_SET_PDEATHSIG), so a timed-out analysis killed by the daemon leaves
    no orphan. If this process's own task fails, the children are killed and reaped.
    """
    counters = mmap.mmap(-1, _COUNTER.size * max(n_tasks, 1))  # shared with the children (MAP_SHARED)

    def total() -> int:
        return sum(_COUNTER.unpack_from(counters, k * _COUNTER.size)[0] for k in range(n_tasks))

    def ticker(k: int, report: bool) -> Callable[[], None]:
        offset = k * _COUNTER.size

        def tick() -> None:
            _COUNTER.pack_into(counters, offset, _COUNTER.unpack_from(counters, offset)[0] + 1)
            if report and progress is not None:
                progress(total())
        return tick

    children: dict[int, tuple[int, int]] = {}  # task -> (pid, read fd)
    _trim_heap()
    try:
        for k in range(1, n_tasks):
            read_fd, write_fd = os.pipe()
            pid = os.fork()
            if pid == 0:  # the child: never returns
                os.close(read_fd)
                _child(work, k, ticker(k, False), write_fd)
            os.close(write_fd)
            children[k] = (pid, read_fd)
        results: list = [None] * n_tasks
        results[0] = work(0, ticker(0, True))
        answers = _collect(children, progress, total)
        for k in range(1, n_tasks):
            answer = answers.get(k)
            if answer is None:  # died without answering: do its part here
                results[k] = work(k, ticker(k, True))
            elif answer[0] == "error":
                raise answer[1]
            else:
                results[k] = answer[1]
        return results
    finally:
        for pid, fd in children.values():
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            try:
                os.waitpid(pid, 0)
            except ChildProcessError:
                pass
            try:
                os.close(fd)
            except OSError:
                pass
        counters.close()


def pack_ragged(arrays: Sequence[np.ndarray]) -> tuple:
    """A list of arrays as one (flat, lengths) pair, or the list itself when their dtypes or
    trailing shapes differ: pickling one array instead of hundreds of small ones (a part's
    columns per layer) took a 353 kB answer from 13 ms to a few.

    Examples
    --------
    >>> packed = pack_ragged([np.array([1, 2]), np.array([], dtype=int), np.array([3])])
    >>> [a.tolist() for a in unpack_ragged(packed)]
    [[1, 2], [], [3]]
    """
    arrays = list(arrays)
    if not arrays or any(a.dtype != arrays[0].dtype or a.shape[1:] != arrays[0].shape[1:] for a in arrays):
        return ("list", arrays)
    return ("flat", np.concatenate(arrays), np.array([len(a) for a in arrays], dtype=np.int64))


def unpack_ragged(packed: tuple) -> list:
    """The list of arrays `pack_ragged` was given (views of one array)."""
    if packed[0] == "list":
        return packed[1]
    _, flat, lengths = packed
    return np.split(flat, np.cumsum(lengths)[:-1])


def _child(work, k: int, tick, write_fd: int) -> None:
    code = 0
    try:
        die_with_parent()
        try:
            message = ("ok", work(k, tick))
        except BaseException as exc:  # noqa: BLE001 - every failure goes back to the parent
            message = ("error", exc)
        try:
            body = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # noqa: BLE001 - an exception that does not pickle
            body = pickle.dumps(("error", RuntimeError(f"{type(message[1]).__name__}: {message[1]} "
                                                       f"(in the process for part {k}; {exc})")))
        view = memoryview(body)
        while view:
            view = view[os.write(write_fd, view):]
    except BaseException:  # noqa: BLE001 - nothing may escape a forked child
        code = 1
    finally:
        os._exit(code)


def _collect(children: dict[int, tuple[int, int]], progress, total) -> dict[int, tuple]:
    """Read every child's pickle until EOF; {task: (kind, value)}, missing for a child that sent none."""
    buffers = {fd: bytearray() for _, fd in children.values()}
    task_of = {fd: k for k, (_, fd) in children.items()}
    open_fds = set(buffers)
    while open_fds:
        ready, _, _ = select.select(list(open_fds), [], [], 0.2)
        for fd in ready:
            chunk = os.read(fd, 1 << 20)
            if chunk:
                buffers[fd] += chunk
            else:
                open_fds.discard(fd)
        if progress is not None:
            progress(total())
    answers = {}
    for fd, data in buffers.items():
        if data:
            try:
                answers[task_of[fd]] = pickle.loads(bytes(data))
            except Exception:  # noqa: BLE001 - a truncated answer (the child was killed while writing)
                pass
    return answers


def _trim_heap() -> None:
    """Give the heap's free memory back to the kernel before forking (glibc malloc_trim).

    After a fork every page is shared copy-on-write, and the parent's next allocations reuse
    its free heap chunks, so each first write to one copies a page; a long-lived process (the
    daemon's worker, a benchmark) holds hundreds of MB of such free memory. Trimmed pages are
    fresh on next use instead: no copy.
    """
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def die_with_parent() -> None:
    """PR_SET_PDEATHSIG (Linux): the kernel kills this process when the thread that forked or
    started it ends (for a process started from the main thread: when its parent dies)."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
