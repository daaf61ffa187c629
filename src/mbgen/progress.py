"""The one progress bar every stage uses (tqdm), so bars look and behave alike."""

from __future__ import annotations

from typing import Iterable

__all__ = ["progress"]


def progress(iterable: Iterable | None, *, desc: str, total: int | None = None, enabled: bool = True,
             initial: int = 0, unit: str = "it"):
    """tqdm over `iterable` (None: a bar moved by `.update(n)`, counting `total` units from
    `initial`); `enabled=False` (the `progress` config key) turns it off."""
    from tqdm.auto import tqdm

    return tqdm(iterable, desc=desc, total=total, initial=initial, unit=unit, disable=not enabled,
                dynamic_ncols=True, leave=False)
