#!/usr/bin/env python3
"""prtbake command line: ``python cli.py --help``.

The program lives in :mod:`prtbake.cli`; this file lets it run from a
checkout without installing.  It is not installed: an install has the
``prtbake`` command and ``python -m prtbake``.
"""
import sys

from prtbake.cli import program

if __name__ == "__main__":
    sys.exit(program())
