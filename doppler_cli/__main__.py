"""``python -m doppler_cli``: the same CLI as the ``doppler`` console script."""

from __future__ import annotations

import sys

from doppler_cli.cli import main

if __name__ == "__main__":
    sys.exit(main())
