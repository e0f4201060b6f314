import sys

from studies.sbc.cli import main

sys.exit(main())
