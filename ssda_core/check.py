"""Shared checks of numbers given on the command line or in a config, made before any work sizes
memory or time by them (in the manner of kornia's ``core/check.py``). Each raises a one-line
:class:`ssda_core.errors.ConfigError` naming the setting (its ``field``; the CLI shows the flag)."""

from __future__ import annotations

import math

from ssda_core.errors import ConfigError

MAX_SEED = 2**63 - 1


def check_range(name: str, value: int, low: int, high: int) -> int:
    """``value`` if ``low <= value <= high``.

    Example:
        >>> check_range("sequences", 4, 1, 9999)
        4
        >>> check_range("sequences", 0, 1, 9999)
        Traceback (most recent call last):
        ...
        ssda_core.errors.ConfigError: sequences must be 1..9,999, got 0
    """
    if not low <= value <= high:
        raise ConfigError(f"{name} must be {low:,}..{high:,}, got {value:,}", field=name)
    return value


def check_seed(seed: int, name: str = "seed") -> int:
    """A random seed numpy and torch both take: 0 .. 2^63 - 1.

    Example:
        >>> check_seed(-1)
        Traceback (most recent call last):
        ...
        ssda_core.errors.ConfigError: seed must be 0..9,223,372,036,854,775,807, got -1
    """
    return check_range(name, seed, 0, MAX_SEED)


def check_positive_finite(name: str, value: float, high: float = math.inf) -> float:
    """``value`` if it is a finite number in (0, ``high``].

    Example:
        >>> check_positive_finite("lr", float("nan"), 1.0)
        Traceback (most recent call last):
        ...
        ssda_core.errors.ConfigError: lr must be a finite number in (0, 1.0], got nan
    """
    if not (math.isfinite(value) and 0 < value <= high):
        raise ConfigError(f"{name} must be a finite number in (0, {high}], got {value}", field=name)
    return value
