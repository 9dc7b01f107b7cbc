"""``python -m planner.cli``: the same as the ``planner`` command."""
import sys

from . import main

sys.exit(main())
