"""``python -m floorjax.cli``: the ``floorjax`` console script."""

import sys

from floorjax.cli import main

sys.exit(main())
