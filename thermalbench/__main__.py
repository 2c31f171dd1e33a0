"""``python -m thermalbench`` runs the command-line interface."""

import sys

from thermalbench.cli import main

sys.exit(main())
