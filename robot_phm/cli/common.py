"""What the commands share: argument types and the words for a history location."""

from __future__ import annotations

import argparse

HISTORY_WHERE = ("a SQLite file, or a postgresql://user@host:port/db URL (password from "
                 "PGPASSWORD, PGPASSFILE / ~/.pgpass or a service file, never in the URL)")


def positive(text: str) -> float:
    value = float(text)
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return value


def non_negative(text: str) -> float:
    value = float(text)
    if not (value >= 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r} must be zero or a positive number")
    return value


def at_least_one(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be a whole number >= 1")
    return value


def chebyshev_order(text: str):
    """Return 'auto' or a Chebyshev order 0..9 from the command line."""
    if text == "auto":
        return text
    try:
        order = int(text)
    except ValueError:
        order = -1
    if not 0 <= order <= 9:
        raise argparse.ArgumentTypeError(f"{text!r}: auto or a whole number 0..9")
    return order
