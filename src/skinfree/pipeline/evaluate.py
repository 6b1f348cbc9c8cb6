"""Evaluate methods and write the paper-style report: :mod:`skinfree.eval` computes, :mod:`skinfree.viz.report`
lays out and draws."""

from __future__ import annotations

import os
from pathlib import Path

from skinfree.data.dataset import GarmentDataset
from skinfree.eval.evaluate import evaluate_methods
from skinfree.eval.methods import Method
from skinfree.viz.report import write_report


def evaluate_and_report(methods: list[Method], data: str | os.PathLike, out: str | os.PathLike, *,
                        images: bool = True, **options) -> tuple[dict, list[Method]]:
    """Evaluate ``methods`` on the test split of ``data`` into ``out`` and write ``report.md`` / ``report.html``
    there (``images``: with side-by-side pictures). ``options`` go to
    :func:`~skinfree.eval.evaluate.evaluate_methods` (``fusion_ablation``, ``progress``, ``templates``).

    Returns:
        The results (see :func:`~skinfree.eval.evaluate.evaluate_methods`) and the methods evaluated.
    """
    results, evaluated = evaluate_methods(methods, data, out, **options)
    write_report(results, GarmentDataset(data), Path(out), evaluated, images=images)
    return results, evaluated
