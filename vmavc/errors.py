"""The one exception type users see for bad input."""


class VmavcError(Exception):
    """A user-facing error: the message names the bad input and how to fix it.

    Stage scripts print it as one line (``error: ...``) and exit with status 2;
    library callers can catch it like any exception.
    """
