"""``python -m xwing ...`` is ``xwing ...``."""

import sys

from xwing.cli import main

sys.exit(main())
