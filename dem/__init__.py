"""dem: a Numba discrete element model of the silo discharge of the seed paper."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("bayescal")  # the distribution that ships both `dem` and `bayescal`
except PackageNotFoundError:  # running from a checkout that was never installed
    __version__ = "0+unknown"
