"""Vantage: plans robotic visual inspection of precision parts."""

from common.version import __version__

__all__ = ["__version__"]
