"""Errors that stop a stage with one clear line naming the parameter or file."""


class PipelineError(Exception):
    """Base: a stage prints `error: <message>` and exits non-zero."""


class ConfigError(PipelineError):
    """An impossible or unknown parameter; the message starts with its dotted name."""


class DataError(PipelineError):
    """A missing, corrupt or inconsistent input file; the message starts with its path."""
