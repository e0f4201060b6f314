import sys

from studies.fidelity.cli import main

sys.exit(main())
