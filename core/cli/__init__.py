"""The ``python -m core`` commands (one module each) and the argument types they share."""

from __future__ import annotations

import argparse
from collections.abc import Callable


def size_type(minimum: int = 1) -> Callable[[str], tuple[int, int]]:
    """An argparse type for ``WxH`` sizes (e.g. ``1920x1080``), each side at least `minimum` px."""

    def parse(text: str) -> tuple[int, int]:
        try:
            width, height = (int(v) for v in text.lower().split("x"))
        except ValueError as err:
            raise argparse.ArgumentTypeError(
                f"size must look like 1920x1080, got {text!r}"
            ) from err
        if width < minimum or height < minimum:
            bound = "positive" if minimum == 1 else f"at least {minimum}x{minimum}"
            raise argparse.ArgumentTypeError(f"size must be {bound}, got {text!r}")
        return width, height

    return parse
