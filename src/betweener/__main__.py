"""TODO docstring: __main__"""

import sys

from betweener.cli import main

sys.exit(main())
