"""`python -m gcs.cli`: the same as `amv-gcs`."""

import sys

from gcs.cli import main

sys.exit(main())
