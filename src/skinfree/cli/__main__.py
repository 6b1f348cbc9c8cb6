"""``python -m skinfree.cli`` (and ``torchrun -m skinfree.cli``): the same as the ``skinfree`` command."""

import sys

from skinfree.cli.main import main

sys.exit(main())
