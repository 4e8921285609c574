"""Errors a user can fix: the CLI prints their message (one line each) and exits non-zero."""


class ExoError(Exception):
    """Base class of errors caused by input (config, files, options), not by a bug."""

    def lines(self) -> list[str]:
        return [str(self)]


class ConfigError(ExoError):
    """A config file or override is invalid; one message line per problem."""

    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__("; ".join(problems))

    def lines(self) -> list[str]:
        return list(self.problems)
