"""``python -m defocus_cl.cli`` runs the ``defocus-cl`` command line, as ``python -m defocus_cl`` does."""
import sys

from .app import main

if __name__ == "__main__":
    sys.exit(main())
