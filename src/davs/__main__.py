"""``python -m davs``: the ``davs`` command line."""

import sys

from davs.cli import main

sys.exit(main())
