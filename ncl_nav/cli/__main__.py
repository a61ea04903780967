"""``python -m ncl_nav.cli`` is the ``ncl-nav`` command."""

import sys

from ncl_nav.cli import main

sys.exit(main())
