"""The one progress bar every stage uses (tqdm), so bars look and behave alike."""

from __future__ import annotations

from typing import Iterable

__all__ = ["progress"]


def progress(iterable: Iterable, *, desc: str, total: int | None = None, enabled: bool = True):
    """tqdm over `iterable`; `enabled=False` (the `progress` config key) turns it off."""
    from tqdm.auto import tqdm

    return tqdm(iterable, desc=desc, total=total, disable=not enabled, dynamic_ncols=True, leave=False)
