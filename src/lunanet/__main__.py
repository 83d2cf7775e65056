"""``python -m lunanet ...`` is the ``lunanet`` command (e.g. ``python -m lunanet train ...``)."""

import sys

from lunanet.cli import main

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
