"""Simulator notices that tell a user of the ``fourierpc`` command line nothing, dropped in its worker processes too.

The CLI drops Lightning's and torch's notices in its own process
([`quiet_notices`][fourierpc.cli.trainer_setup.quiet_notices]). Demonstration and rollout workers are
``spawn`` processes that import the simulators afresh, so a filter set in the CLI's process does not reach
them: every worker printed ManiSkill's "mani_skill is not installed with git" and "No initial pose set for
actor builder of goal_region" (92 of the 104 lines of a piped ``fourierpc demos maniskill``). The CLI sets
[`QUIET_ENV`][fourierpc._notices.QUIET_ENV], which workers inherit, and each worker calls
[`inherit_quiet_notices`][fourierpc._notices.inherit_quiet_notices] first. A library user who sets nothing
keeps every notice.
"""

from __future__ import annotations

import logging
import os

__all__ = ["QUIET_ENV", "drop_messages", "inherit_quiet_notices", "quiet_sim_notices"]

QUIET_ENV = "FOURIERPC_QUIET_NOTICES"
"""Environment variable that the CLI sets to ``1``; worker processes then drop the notices below."""

_DROPPED: dict[str, tuple[str, ...]] = {
    # ManiSkill's logger (its name has a trailing space): RecordEpisode's commit lookup of a pip install, and
    # the goal marker that some of its tabletop tasks build without a pose (printed on each env build of those).
    "mani_skill ": ("mani_skill is not installed with git", "No initial pose set for actor builder of goal_region"),
}


class _DropMessages(logging.Filter):
    """Drops the records whose message starts with one of ``prefixes`` or contains one of ``substrings``."""

    def __init__(self, prefixes: tuple[str, ...] = (), substrings: tuple[str, ...] = ()) -> None:
        super().__init__()
        self.prefixes = prefixes
        self.substrings = substrings

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        return not (message.startswith(self.prefixes) or any(s in message for s in self.substrings))


def drop_messages(logger: str, prefixes: tuple[str, ...] = (), substrings: tuple[str, ...] = ()) -> None:
    """Drop ``logger``'s records that start with one of ``prefixes`` or contain one of ``substrings``.

    Idempotent: the same filter is added to a logger once.

    Args:
        logger: The logger's name (as given to ``logging.getLogger``).
        prefixes: Message prefixes to drop.
        substrings: Message substrings to drop.
    """
    log = logging.getLogger(logger)
    for f in log.filters:
        if isinstance(f, _DropMessages) and (f.prefixes, f.substrings) == (prefixes, substrings):
            return
    log.addFilter(_DropMessages(prefixes, substrings))


def quiet_sim_notices() -> None:
    """Drop the simulators' uninformative notices in this process (idempotent; imports no simulator)."""
    for name, prefixes in _DROPPED.items():
        drop_messages(name, prefixes=prefixes)


def inherit_quiet_notices() -> None:
    """In a worker process: drop the simulators' notices when the process that started it asked for it."""
    if os.environ.get(QUIET_ENV, "") == "1":
        quiet_sim_notices()
