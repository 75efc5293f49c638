"""``python -m rdverify``: the same as the ``rdverify`` command."""

import sys

from rdverify.cli import main

sys.exit(main())
