import sys

from studies.agreement_yade.cli import main

sys.exit(main())
