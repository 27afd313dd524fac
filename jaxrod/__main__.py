"""`python -m jaxrod`: the `jaxrod` command line."""

import sys

from ._cli import main

sys.exit(main())
