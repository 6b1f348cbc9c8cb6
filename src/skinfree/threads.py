"""Torch thread counts that fit the machine.

torch's default (one intra-op thread per core) oversubscribes a machine where other processes already use
cores: its threads spin-wait on each other, and on 2 cores with one other job a prediction ran 6x slower
than with 1 thread. The default here counts the cores this process may use and takes away the ones the
system's run queue already keeps busy (1-minute load average), then shares the rest among ``jobs``.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Iterator

from skinfree.errors import SkinfreeError


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity; all cores where that is unknown)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def default_threads(jobs: int = 1) -> int:
    """Threads per job: the cores not busy with other work, shared among ``jobs`` (at least 1)."""
    cores = available_cores()
    try:
        busy = int(os.getloadavg()[0] + 0.5)
    except (AttributeError, OSError):
        busy = 0
    return max(1, (cores - min(busy, cores - 1)) // max(1, jobs))


def set_threads(threads: int | None = None, jobs: int = 1) -> int:
    """Set torch's intra-op threads to ``threads`` (None: :func:`default_threads`); returns the count."""
    import torch

    if threads is not None and threads < 1:
        raise SkinfreeError(f"--threads must be >= 1, got {threads}")
    n = int(threads) if threads else default_threads(jobs)
    torch.set_num_threads(n)
    return n


@contextmanager
def single_thread() -> Iterator[None]:
    """Run the block with one torch thread, then restore the count: for results that must not depend on the
    machine (a parallel sum adds in another order, and a garment's remeshing then keeps other vertices)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)
