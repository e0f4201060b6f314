import sys

from studies.agreement_heap.study import main

sys.exit(main())
