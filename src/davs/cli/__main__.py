import sys

from davs.cli import main

sys.exit(main())
