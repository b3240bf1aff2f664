"""``python -m ins_fg`` runs the command-line interface."""
import sys

from .cli import main

sys.exit(main())
