"""``python -m prtbake``: the command line, as the ``prtbake`` command."""

import sys

from prtbake.cli import program

if __name__ == "__main__":
    sys.exit(program())
