"""Guardian: companion-computer flight application for two PX4 guardian multicopters."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("guardian")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+source"
