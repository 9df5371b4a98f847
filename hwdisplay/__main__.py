"""``python -m hwdisplay`` runs the command line."""

import sys

from hwdisplay.cli import main

sys.exit(main())
