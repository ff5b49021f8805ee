"""Error kinds that decide the exit status: bad input is the user's to fix (exit 2)."""

from __future__ import annotations


class UserError(Exception):
    """Bad input (config, preset, env id, artifact): one line on stderr, exit status 2."""

    exit_code = 2


class NonFiniteLossError(RuntimeError):
    """A loss became NaN or inf; the run is marked FAILED with the loss and update named."""


def cause(exc: BaseException, limit: int = 300) -> str:
    """What went wrong, on one line: the exception's kind and its own words (a missing key,
    a shape, a digest), whitespace folded and cut to `limit` characters."""
    words = " ".join(str(exc).split())
    text = f"{type(exc).__name__}: {words}" if words else type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."
