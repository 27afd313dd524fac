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


def save_figure(fig, out: str, name: str, dpi: int = 110) -> str:
    """Save a matplotlib figure as `out/name` (creating `out`), close it, return the path."""
    import os

    import matplotlib.pyplot as plt

    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, name)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def write_json(report: dict, out: str, name: str, indent: int = 2) -> str:
    """Write `report` as JSON to `out/name` (creating `out`), return the path."""
    import json
    import os

    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, name)
    with open(path, "w") as fh:
        json.dump(report, fh, indent=indent)
    return path


def print_report(report: dict, keys=None, width: int = 18) -> None:
    """Print `key: value` lines of a report (all keys, or `keys` in order)."""
    for key in report if keys is None else keys:
        print(f"{key:>{width}}: {report[key]}")
