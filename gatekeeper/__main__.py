"""`python -m gatekeeper` is the same as the `gatekeeper` console script."""

import sys

from gatekeeper.cli import entry

sys.exit(entry())
