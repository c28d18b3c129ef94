"""``python -m etverify.cli``: the same as the ``etverify`` command."""

import sys

from etverify.cli._main import main

sys.exit(main())
