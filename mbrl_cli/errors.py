"""Error kinds that decide the exit status: bad input is the user's to fix (exit 2)."""

from __future__ import annotations


class UserError(Exception):
    """Bad input (config, preset, env id, artifact): one line on stderr, exit status 2."""

    exit_code = 2


class NonFiniteLossError(RuntimeError):
    """A loss became NaN or inf; the run is marked FAILED with the loss and update named."""
