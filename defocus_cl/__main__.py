"""``python -m defocus_cl`` runs the ``defocus-cl`` command line."""
import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
