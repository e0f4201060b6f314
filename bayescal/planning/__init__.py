"""`bayescal plan`: the next experiment chosen by expected information gain. Candidate experiments (a small
TOML: experiment files and measurement uncertainties, :mod:`bayescal.planning.candidates`), each one's
surrogate from its campaign with its total variance, and the nested Monte Carlo EIG over today's posterior
draws (:mod:`bayescal.planning.eig`), ranked (:mod:`bayescal.planning.plan`).
Stage: after inference and joint, before diagnostics (docs/planning.md); imports point only down."""
