"""Argument parsers shared by the `jaxrod` subcommands."""

import argparse
import math


def number(name, *, low=None, strict=False, high=None):
    """An argparse `type` for a finite float, optionally bounded below (`> low` if `strict`,
    else `>= low`) and above (`< high`)."""

    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{name} must be finite, got {text}")
        if low is not None and (value <= low if strict else value < low):
            raise argparse.ArgumentTypeError(
                f"{name} must be {'>' if strict else '>='} {low:g}, got {text}"
            )
        if high is not None and not value < high:
            raise argparse.ArgumentTypeError(f"{name} must be < {high:g}, got {text}")
        return value

    return parse


def integer(name, low, high):
    """An argparse `type` for an integer in `[low, high]`."""

    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{name} must be in [{low}, {high}], got {text}")
        return value

    return parse
