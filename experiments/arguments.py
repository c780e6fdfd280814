"""Argument types the benches and studies share: numbers checked at parse time, so a bad value is a usage
error naming the option, never a traceback later."""
from __future__ import annotations

import argparse
import math


def number(cast, minimum: float, strict: bool):
    """An argparse type: ``cast(text)``, finite, > ``minimum`` (``strict``) or >= it, else a clear error."""
    what = f"{'an integer' if cast is int else 'a number'} {'>' if strict else '>='} {minimum:g}"

    def parse(text: str):
        try:
            v = cast(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what}, got {text!r}") from None
        if not math.isfinite(v) or (v <= minimum if strict else v < minimum):
            raise argparse.ArgumentTypeError(f"{what}, got {text}")
        return v
    return parse


positive_int = number(int, 1, strict=False)
non_negative_int = number(int, 0, strict=False)
positive_float = number(float, 0.0, strict=True)
non_negative_float = number(float, 0.0, strict=False)
