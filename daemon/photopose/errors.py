"""Errors the command line reports as exit status 2 (bad usage or input) or 1 (measurement failed)."""

from __future__ import annotations

import os


class InputError(Exception):
    """Bad input: names the file (and line, field) and what is wrong. CLI exit status 2."""

    def __init__(self, path: str | os.PathLike | None, problem: str, line: int | None = None, field: str | None = None):
        self.path = None if path is None else os.fspath(path)
        self.line = line
        self.field = field
        self.problem = problem
        super().__init__(str(self))

    def __str__(self) -> str:
        where = self.path or ""
        if self.line is not None:
            where += f":{self.line}"
        if self.field:
            where += f": field '{self.field}'"
        return f"{where}: {self.problem}" if where else self.problem


class MeasurementError(Exception):
    """The measurement failed (too few targets, a quality gate). CLI exit status 1.

    `json` is the object `--json` prints on stdout (SPEC.md §5: one JSON object even on
    failure), e.g. a refused pose with its PLC error code; without it `{"error": message}`."""

    def __init__(self, message: str, json: dict | None = None):
        self.json = json
        super().__init__(message)
