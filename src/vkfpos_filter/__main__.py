"""``python -m vkfpos_filter`` runs the ``vkfpos`` command."""

import sys

from .cli import main

sys.exit(main())
