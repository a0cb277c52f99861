"""The errors that mean bad input: the command line turns each into exit status 2 and
one message that names the problem, with no traceback."""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["InputError", "ScenarioError"]


class InputError(Exception):
    """Bad input (a file, an option, a value); its text names the problem."""


class ScenarioError(InputError, ValueError):
    """A scenario (or suite) that cannot be run; ``problems`` holds one message per problem."""

    def __init__(self, problems: Sequence[str], source: str = "scenario"):
        self.problems = list(problems)
        self.source = source
        super().__init__("\n".join(f"{source}: {p}" for p in self.problems))
