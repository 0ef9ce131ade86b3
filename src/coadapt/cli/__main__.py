"""``python -m coadapt.cli``: the same as the ``coadapt`` command."""

import sys

from coadapt.cli import main

sys.exit(main())
