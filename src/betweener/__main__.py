"""``python -m betweener``: the command line (cli.py)."""

import sys

from betweener.cli import main

sys.exit(main())
