"""``python -m cli``: the ``towerscan`` command."""

import sys

from cli.main import main

sys.exit(main())
