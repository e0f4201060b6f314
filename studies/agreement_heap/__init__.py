"""The heap agreement study: LIGGGHTS 3.8 and our DEM on the lifted-cylinder angle-of-repose test (issue 28
item 2). `python -m studies.agreement_heap status|run|analyse`; see README.md in this folder."""
