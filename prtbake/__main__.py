"""``python -m prtbake``: the command line, as the ``prtbake`` command."""

import sys

from prtbake.cli import main

if __name__ == "__main__":
    sys.exit(main())
