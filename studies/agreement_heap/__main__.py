import sys

from studies.agreement_heap.cli import main

sys.exit(main())
