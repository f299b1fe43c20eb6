"""``python -m manipred.training.sweep ...``: the same as ``manipred sweep ...``."""
import sys

from manipred.training.sweep.cli import standalone

sys.exit(standalone(sys.argv[1:]))
