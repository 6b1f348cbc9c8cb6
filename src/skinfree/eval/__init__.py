"""Evaluation: metrics (RMSE, Hausdorff, STED, penetration), the methods compared and their cached predictions,
and the evaluation of methods on a dataset's test clips (the report is :mod:`skinfree.viz.report`)."""
