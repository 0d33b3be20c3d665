"""Harpy: traffic science from drone footage."""

__version__ = "0.1.0"
