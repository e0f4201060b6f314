"""Agreement study with YADE 2023.02a (issue 31 item 1): python -m studies.agreement_yade."""
