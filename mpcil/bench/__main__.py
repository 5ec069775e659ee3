"""``python -m mpcil.bench``: see :mod:`mpcil.bench.cli`."""

import sys

from mpcil.bench.cli import main

sys.exit(main())
