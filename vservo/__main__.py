"""`python -m vservo` is the `vservo` command."""

import sys

from vservo.daemon.cli import main

sys.exit(main())
