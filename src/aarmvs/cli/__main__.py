"""``python -m aarmvs.cli`` (and ``torchrun -m aarmvs.cli ...``) run the command-line interface."""

import sys

from aarmvs.cli import main

sys.exit(main())
