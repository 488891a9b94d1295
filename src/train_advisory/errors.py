"""The one error type for bad input: it names the source, the field and what is wrong."""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from a file, a message or the command line.

    ``source`` names where it came from (a file path, a topic, a bag), ``field`` the key or field
    (dotted path, list indices in brackets), ``problem`` what is wrong with it.
    """

    def __init__(self, source: str, field: str | None, problem: str):
        self.source = str(source)
        self.field = field
        self.problem = problem
        where = f"{self.source}: {field}" if field else self.source
        super().__init__(f"{where}: {problem}")
