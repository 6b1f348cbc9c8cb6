"""The ``skinfree`` command: argparse lives here only, one module per command group.

``main`` builds the parser; :mod:`~skinfree.cli.data_import`, :mod:`~skinfree.cli.stages`,
:mod:`~skinfree.cli.evaluate` and :mod:`~skinfree.cli.motion` each add their sub-commands. Handlers import
the library lazily, so that ``skinfree --help`` does not load the simulator, fusion or the trainer.
"""

from skinfree.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
