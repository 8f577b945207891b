"""``python -m stream.cli`` is ``kfm``."""

import sys

from stream.cli import main

sys.exit(main())
