"""User-facing errors: one line that says what is wrong and how to mend it."""

from __future__ import annotations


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
