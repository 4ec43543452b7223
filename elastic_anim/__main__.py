"""``python -m elastic_anim``: see cli.py."""

import sys

from .cli import main

sys.exit(main())
