"""``python -m manipred.sweep ...``: the same as ``manipred sweep ...``."""
import sys

from manipred.sweep.cli import standalone

sys.exit(standalone(sys.argv[1:]))
