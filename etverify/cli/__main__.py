"""``python -m etverify.cli``: the same as the ``etverify`` command."""

import sys

from etverify.cli import main

sys.exit(main())
