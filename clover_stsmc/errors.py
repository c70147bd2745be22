"""What the user is told: errors (one line that says what is wrong and how to mend it) and the
log lines of the node and the simulator."""

from __future__ import annotations

import logging
import os
import sys


class UserError(Exception):
    """Bad input from the user (file, flag, environment). The CLI prints it on one line, exit 2."""

    exit_code = 2


class ConfigError(UserError):
    def __init__(self, source: str, field: str, problem: str, line: int | None = None):
        where = f"{source}:{line}" if line is not None else source
        # A key is the user's text: a newline or a control character in it must not break the
        # one-line message.
        shown = field if field.isprintable() else repr(field)
        super().__init__(f"{where}: {shown}: {problem}")
        self.source, self.field, self.problem, self.line = source, field, problem, line


# What the node and the simulator say goes through `logging` (module loggers under clover_stsmc.*
# and sitl.*); the entry points set the handler up once with setup_logging.
_SYSLOG = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}
LEVELS = ("debug", "info", "warning", "error")


class _Formatter(logging.Formatter):
    """On a terminal or in a file: the message, its level written out unless it is info. Under
    systemd (stderr is the journal): sd-daemon's "<N>" prefix, which journald turns into the
    entry's priority (`journalctl -p warning` then shows only what matters)."""

    def __init__(self, journal: bool):
        super().__init__()
        self.journal = journal

    def format(self, record):
        msg = record.getMessage()
        if record.exc_info:
            msg += "\n" + self.formatException(record.exc_info)
        tag = "sitl: " if record.name.split(".")[0] == "sitl" else ""
        if self.journal:
            return f"<{_SYSLOG.get(record.levelno, 6)}>{tag}{msg}"
        level = "" if record.levelno == logging.INFO else f"{record.levelname.lower()}: "
        return f"{tag}{level}{msg}"


def _stderr_is_the_journal() -> bool:
    # systemd sets JOURNAL_STREAM=DEV:INODE for a service whose output goes to the journal.
    try:
        dev, ino = (int(v) for v in os.environ["JOURNAL_STREAM"].split(":"))
        st = os.fstat(sys.stderr.fileno())
        return (st.st_dev, st.st_ino) == (dev, ino)
    except (KeyError, ValueError, OSError, AttributeError):
        return False


class _StderrHandler(logging.StreamHandler):
    # Whatever sys.stderr is when a line is written (a test's capture, a redirected stream).
    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _):
        pass


def setup_logging(level: str = "info"):
    """One stderr handler on the root logger for both packages (replacing one set before)."""
    root = logging.getLogger()
    for h in [h for h in root.handlers if getattr(h, "_clover_stsmc", False)]:
        root.removeHandler(h)
    h = _StderrHandler()
    h._clover_stsmc = True
    h.setFormatter(_Formatter(_stderr_is_the_journal()))
    root.addHandler(h)
    root.setLevel(getattr(logging, level.upper()))
    # numba's compiler logs its bytecode at debug: hundreds of thousands of lines while it compiles
    logging.getLogger("numba").setLevel(max(logging.WARNING, root.level))
