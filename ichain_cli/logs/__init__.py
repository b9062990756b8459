"""MCAP <-> Episode: the ichain-log/1 writer, reader and validator (docs/log-format.md)."""

from ichain_cli.logs.frames import Episode, Gap, Problem
from ichain_cli.logs.reader import check_log, iter_episodes, read_episode, read_raw
from ichain_cli.logs.writer import LogWriter, write_steps

__all__ = ["Episode", "Gap", "LogWriter", "Problem", "check_log", "iter_episodes", "read_episode", "read_raw",
           "write_steps"]
