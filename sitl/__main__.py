"""``python -m sitl`` is ``uwb-sitl``."""

import sys

from sitl.cli import main

sys.exit(main())
