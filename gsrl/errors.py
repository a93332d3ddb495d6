"""The one error type of bad input: every check raises it, the launcher prints it as one line."""


class ConfigError(ValueError):
    """A bad configuration value; its message is one line naming the key, the value and what is allowed."""
