"""The package's error for a configuration or an input that cannot run.

It lives in a module of its own, below every other, so that a stage package can raise it
without importing the configuration layer that imports the stages.
"""

__all__ = ["ConfigError"]


class ConfigError(ValueError):
    """A configuration that cannot run, explained in one message."""
