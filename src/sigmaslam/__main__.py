"""``python -m sigmaslam``: the same command line as the ``sigmaslam`` script."""

import sys

from .cli.main import main

if __name__ == "__main__":
    sys.exit(main())
