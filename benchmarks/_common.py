"""Helpers the benchmark scripts share (they run as scripts, so this folder is on ``sys.path``)."""

from __future__ import annotations

import statistics
import time


def timeit(fn, repeat: int = 5, warmup: int = 1) -> float:
    """Median seconds of ``repeat`` calls of ``fn`` after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def open_run(run: str, data: str | None, garment: str | None, fusion=None):
    """(GarmentPredictor, garment) of a trained run, or a SkinfreeError naming what is wrong."""
    from skinfree.errors import SkinfreeError
    from skinfree.fusion.predict import GarmentPredictor

    gp = GarmentPredictor(run, data, fusion)
    g = garment or gp.templates[0]
    if g not in gp.templates:
        raise SkinfreeError(f"{run} was trained on {', '.join(gp.templates)}, not {g!r}")
    return gp, g
