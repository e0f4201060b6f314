"""A synthetic heap-angle measurement from a DEM run on the silo posterior's ridge (issue 30 item 3)."""
