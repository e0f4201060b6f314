"""bayescal: Bayesian calibration of DEM contact parameters against silo discharge."""

__version__ = "0.1.0"
