"""`python -m backend.cli`: the same as `pepper-grasp`."""

import sys

from backend.cli.main import main

sys.exit(main())
