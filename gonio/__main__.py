"""``python -m gonio`` is the ``gonio`` command."""

import sys

from gonio.cli.main import main

if __name__ == "__main__":
    sys.exit(main())
