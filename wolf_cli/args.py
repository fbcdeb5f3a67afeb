"""Argument types shared by the subcommands of every package."""

from __future__ import annotations

import argparse
from collections.abc import Callable


def comma_floats(counts: tuple[int, ...], what: str) -> Callable[[str], tuple[float, ...]]:
    """An argparse type for 'a,b,c' with one of `counts` numbers; `what` names the form
    ('x,y,z[,yaw]') in the one-line error."""

    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"expected {what}, got '{text}'") from exc
        if len(values) not in counts:
            raise argparse.ArgumentTypeError(f"expected {what}, got '{text}'")
        return values

    return parse
