"""Rerun traces of executions, logs and model stores: the only package that imports rerun."""

from ichain_cli.trace.layout import blueprint
from ichain_cli.trace.sink import (ExecutionTrace, Recording, RerunTarget, check_display, check_listening, has_display,
                                   log_path, parse_target)

__all__ = ["ExecutionTrace", "Recording", "RerunTarget", "blueprint", "check_display", "check_listening", "has_display", "log_path",
           "parse_target"]
