"""`python -m mrhmm` runs the command-line interface, like `mrhmm`."""

import sys

from .cli import main

sys.exit(main())
