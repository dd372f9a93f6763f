"""``python -m robonet ...``: the ``robonet`` command (:mod:`robonet.cli`)."""

import sys

from robonet.cli import main

sys.exit(main())
