"""MCAP <-> Episode: the ichain-log/1 writer, reader and validator (DESIGN.md §3)."""

from ichain_cli.logs.reader import Episode, Gap, Problem, check_log, iter_episodes, read_episode, read_raw
from ichain_cli.logs.writer import LogWriter, write_steps

__all__ = ["Episode", "Gap", "LogWriter", "Problem", "check_log", "iter_episodes", "read_episode", "read_raw",
           "write_steps"]
