"""balbot's own warning category (tests turn it into errors)."""

__all__ = ["BalbotWarning"]


class BalbotWarning(UserWarning):
    """A result is usable but something about it deserves attention."""
