"""Several experiments in one calibration: a joint file of experiment files over shared parameters, the joint
likelihood (errors common to several experiments entered once), the joint posterior and its conflict checks.
Stage: after inference, before diagnostics (docs/joint.md)."""
