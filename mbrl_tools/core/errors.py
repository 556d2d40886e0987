"""User-facing errors: the CLI prints them as one line and exits non-zero."""


class MbrlError(Exception):
    """Bad input or an artifact that does not fit; the message says what and why."""
