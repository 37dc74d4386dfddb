"""The project's exception types. The CLI turns any LusegError into one line and exit code 2."""


class LusegError(Exception):
    """A user-facing error: bad input, bad config, a missing run. The message is the whole story."""


class DatasetError(LusegError):
    """A dataset file or split entry is missing or malformed. The message names the file and the fault."""
