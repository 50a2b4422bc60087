"""``python -m pneumatic_cascade.cli``."""

import sys

from pneumatic_cascade.cli import main

sys.exit(main())
