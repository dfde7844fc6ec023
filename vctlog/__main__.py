"""``python -m vctlog``: the command line, as the ``vctlog`` script runs it."""

import sys

from vctlog.cli import main

sys.exit(main())
