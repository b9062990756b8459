"""Rerun traces of executions, logs and model stores: the only package that imports rerun.

`target` parses and checks where a recording goes without importing rerun (command lines stay
quick to start); `layout`, `sink` and `inspect` do the logging.
"""
