"""``python -m aarmvs`` (and ``torchrun -m aarmvs ...``) run the command-line interface."""

import sys

from aarmvs.cli import main

sys.exit(main())
