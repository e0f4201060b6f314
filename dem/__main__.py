"""`python -m dem` runs the `dem` command line."""

from dem.cli import main

raise SystemExit(main())
