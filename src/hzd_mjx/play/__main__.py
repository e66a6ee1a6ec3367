"""`python -m hzd_mjx.play`: see `hzd_mjx.play.cli`."""

import sys

from hzd_mjx.play.cli import main

sys.exit(main())
