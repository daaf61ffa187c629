"""Files every stage writes: atomic writes, and `.npz` files with a JSON header.

A stage's outputs must never look complete when they are not, so every file goes through a
temporary file in the same folder and is renamed into place. The temporary file is created with
the user's umask (not `mkstemp`'s 0600), so collaborators sharing a run folder can read results.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

__all__ = ["atomic_write", "atomic_write_text", "write_npz", "read_npz", "json_default", "save_npy"]


def atomic_write(path: str | os.PathLike, write: Callable[[str], Any]) -> Path:
    """Call ``write(tmp)`` on a temporary path beside `path`, then rename it onto `path`.

    No half-written file is ever seen under `path`; on any error the temporary file is removed.
    The file gets the permissions of a plain ``open(path, "w")`` (0666 less the umask).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
    # os.open applies the umask to 0o666, as open() does
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    os.close(fd)
    try:
        write(str(tmp))
        os.replace(tmp, path)
    except BaseException:
        if tmp.exists():
            tmp.unlink()
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """`atomic_write` of a text file."""
    return atomic_write(path, lambda t: Path(t).write_text(text))


def save_npy(path: str | os.PathLike, array) -> Path:
    """`atomic_write` of one array as `.npy`."""

    def write(tmp):
        with open(tmp, "wb") as fh:
            np.save(fh, array)

    return atomic_write(path, write)


def write_npz(path: Path, arrays: Mapping[str, Any], header: Mapping, *, compressed: bool = False) -> Path:
    """Write arrays plus a JSON header (`header` key) to one `.npz`, atomically."""
    path = Path(path)
    data = {"header": np.array(json.dumps(dict(header), sort_keys=True, default=json_default)), **arrays}

    def write(tmp):
        with open(tmp, "wb") as fh:
            (np.savez_compressed if compressed else np.savez)(fh, **data)

    atomic_write(path, write)
    return path


def read_npz(path: str | os.PathLike, fmt: str, version: int, what: str) -> tuple[dict, dict]:
    """Read a `write_npz` file: (arrays without the header, header), checked for format and version.

    Every problem is a ValueError (FileNotFoundError when absent) that names the file and `what` it
    should have been.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such {what} file")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {key: z[key] for key in z.files}
    except Exception as exc:  # zipfile/pickle errors carry no file name
        raise ValueError(f"{path}: not a readable {what} file ({exc})") from exc
    if "header" not in arrays:
        raise ValueError(f"{path}: not an mbgen {what} file (no header)")
    try:
        header = json.loads(str(arrays.pop("header")))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: {what} header is not JSON ({exc})") from exc
    if header.get("format") != fmt:
        raise ValueError(f"{path}: format '{header.get('format')}' is not '{fmt}'")
    if header.get("version", 0) > version:
        raise ValueError(f"{path}: {what} format version {header['version']} is newer than this mbgen reads ({version})")
    return arrays, header


def json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Mapping):
        return dict(x)
    raise TypeError(f"not JSON-serialisable: {type(x)}")
