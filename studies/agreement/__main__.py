import sys

from studies.agreement.cli import main

sys.exit(main())
