"""``python -m afm``: the command line of :mod:`afm.cli`."""

import sys

from afm.cli import main

if __name__ == "__main__":
    sys.exit(main())
