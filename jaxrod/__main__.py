"""`python -m jaxrod`: the `jaxrod` command line."""

import sys

from ._cli.main import main

sys.exit(main())
