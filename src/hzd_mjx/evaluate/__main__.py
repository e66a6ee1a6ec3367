"""`python -m hzd_mjx.evaluate`: see `hzd_mjx.evaluate.cli`."""

import sys

from hzd_mjx.evaluate.cli import main

sys.exit(main())
