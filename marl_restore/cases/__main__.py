"""``python -m marl_restore.cases ieee123 --check`` (or ``--write``): the partition tool's CLI."""

import sys

from .partition import main

sys.exit(main())
