"""The error types the program reports in one line: bad input (it names the source, the field and
what is wrong) and an output it could not write (it names the file and the cause)."""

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


class OutputError(OSError):
    """An output file that could not be written (full disk, file-size limit, permission, I/O
    error). Raised by :mod:`train_advisory.io.atomic`, which has left the previous file, if any,
    as it was; ``path`` is the file meant, not a temporary one."""

    def __init__(self, path, cause: OSError):
        self.path = str(path)
        self.cause = cause
        super().__init__(cause.errno, f"cannot write {self.path}: {cause.strerror or cause}")

    def __str__(self) -> str:
        return self.strerror
