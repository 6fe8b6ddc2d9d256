"""Argument types for the ``swarm`` parser: each checks one bound and names it, so a bad
value ends as one ``usage: ... error: argument --x: ...`` line with exit status 2 (argparse's
own convention), never as a traceback from deep inside a command."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def positive_seconds(text: str) -> float:
    """A finite duration > 0 [s]."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, found {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number of seconds > 0, found {text}")
    return v


def bounded_float(lo: float, hi: float, why: str = "") -> Callable[[str], float]:
    """A finite float in ``[lo, hi]``; ``why`` says where the bound comes from."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, found {text!r}") from None
        if not (math.isfinite(v) and lo <= v <= hi):
            raise argparse.ArgumentTypeError(
                f"expected a number in [{lo:g}, {hi:g}]{why}, found {text}")
        return v

    return parse


def bounded_int(lo: int, hi: int, why: str = "") -> Callable[[str], int]:
    """An integer in ``[lo, hi]``; ``why`` says where the bound comes from."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, found {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected a whole number in [{lo}, {hi}]{why}, "
                                             f"found {v}")
        return v

    return parse
