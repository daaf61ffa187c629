"""Reading greyscale and labelled volumes: multi-page TIFF, a folder of 2-D TIFF slices, .npy, raw, .mat.

Every reader returns an array with axes (plane, row, column) and checks what it read: a clear
ValueError naming the file when the volume is empty, not 3-D, holds no real numbers (text, Python
objects, complex values), has NaN/inf voxels or (raw) does not match the given shape and dtype.
Nothing is written.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["VOLUME_SUFFIXES", "check_numeric", "check_volume", "read_npy", "read_volume"]

VOLUME_SUFFIXES = (".tif", ".tiff", ".npy", ".raw", ".bin", ".mat")


def read_volume(
    path: str | os.PathLike,
    *,
    raw_shape=None,
    raw_dtype=None,
    raw_order: str = "C",
    mat_key: str | None = None,
    mmap: bool = True,
) -> np.ndarray:
    """Read a 3-D volume from a file or a folder of 2-D TIFF slices.

    Parameters
    ----------
    path : path
        A multi-page .tif/.tiff, a folder of 2-D .tif/.tiff slices (sorted by name, one plane each),
        a .npy, a raw binary (.raw/.bin or any other suffix when `raw_shape` is given) or a .mat.
    raw_shape : tuple of 3 ints, optional
        (planes, rows, columns) of a raw file; required for raw.
    raw_dtype : str, optional
        NumPy dtype of a raw file including byte order, e.g. ``"<u2"``; required for raw.
    raw_order : {"C", "F"}
        Memory order of a raw file.
    mat_key : str, optional
        Variable to read from a .mat; by default the only 3-D array in it.
    mmap : bool
        Memory-map .npy and raw files instead of reading them in (large volumes).

    Returns
    -------
    ndarray of shape (n0, n1, n2)
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"{path}: no such file or folder")
    if path.is_dir():
        vol = _read_slices(path)
    else:
        suffix = path.suffix.lower()
        try:
            if suffix in (".tif", ".tiff"):
                import tifffile

                vol = tifffile.imread(path)
            elif suffix == ".npy":
                vol = read_npy(path, mmap=mmap)
            elif suffix == ".mat":
                vol = _read_mat(path, mat_key)
            elif raw_shape is not None or suffix in (".raw", ".bin"):
                vol = _read_raw(path, raw_shape, raw_dtype, raw_order, mmap)
            else:
                raise ValueError(f"{path}: unknown volume format {suffix!r}; expected one of {', '.join(VOLUME_SUFFIXES)}")
        except ValueError as exc:
            if str(exc).startswith(str(path)):
                raise
            raise ValueError(f"{path}: cannot read volume ({exc})") from exc
        except Exception as exc:  # a truncated or corrupt file: say which and why
            raise ValueError(f"{path}: cannot read volume ({type(exc).__name__}: {exc})") from exc
    return check_volume(vol, str(path))


def check_volume(vol: np.ndarray, name: str = "volume") -> np.ndarray:
    """Check a volume is a non-empty, finite, 3-D numeric array; returns it unchanged."""
    vol = np.asarray(vol) if not isinstance(vol, np.ndarray) else vol
    if vol.ndim == 4 and 1 in (vol.shape[0], vol.shape[-1]):
        vol = vol.reshape([s for s in vol.shape if s != 1] if vol.shape.count(1) == 1 else vol.shape[:3])
    if vol.ndim != 3:
        raise ValueError(f"{name}: expected a 3-D volume (planes, rows, columns), got shape {vol.shape}")
    if vol.size == 0:
        raise ValueError(f"{name}: volume is empty (shape {vol.shape})")
    check_numeric(vol, name)
    if vol.dtype.kind == "f":
        bad = _count_nonfinite(vol)
        if bad:
            raise ValueError(f"{name}: volume has {bad} NaN or infinite voxels")
    return vol


_KINDS = {"c": "complex numbers", "U": "text", "S": "text (bytes)", "O": "Python objects",
          "V": "structured records", "M": "dates", "m": "time spans"}


def check_numeric(array: np.ndarray, name: str = "array") -> np.ndarray:
    """Check an array holds real numbers (bool, integer or float); returns it unchanged."""
    kind = array.dtype.kind
    if kind not in "biuf":
        raise ValueError(f"{name}: holds {_KINDS.get(kind, 'values that are not numbers')} (dtype {array.dtype}); "
                         f"a grain or volume file must hold real numbers (integers or floats)")
    return array


def read_npy(path: str | os.PathLike, *, mmap: bool = False) -> np.ndarray:
    """A .npy file's array, never unpickling; ValueError naming the file when it cannot be read."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            version = np.lib.format.read_magic(fh)
            read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            dtype = read_header(fh)[2]
    except Exception as exc:  # numpy raises several types for a file that is not a .npy
        raise ValueError(f"{path}: unreadable or truncated .npy ({type(exc).__name__}: {exc})") from exc
    if dtype.hasobject:
        raise ValueError(f"{path}: holds Python objects (dtype {dtype}), which are not read (unpickling runs "
                         f"code); save the numbers themselves, e.g. numpy.save(path, array.astype(float))")
    try:
        return np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
    except Exception as exc:  # a truncated or corrupt file: say which and why
        raise ValueError(f"{path}: unreadable or truncated .npy ({type(exc).__name__}: {exc})") from exc


def _count_nonfinite(vol, chunk=64):
    # plane chunks: a 512³ float volume never needs a second full-size boolean copy
    return sum(int((~np.isfinite(vol[i : i + chunk])).sum()) for i in range(0, vol.shape[0], chunk))


def _read_slices(folder: Path) -> np.ndarray:
    import tifffile

    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".tif", ".tiff"))
    if not files:
        raise ValueError(f"{folder}: folder has no .tif/.tiff slices")
    first = tifffile.imread(files[0])
    if first.ndim != 2:
        raise ValueError(f"{files[0]}: expected a 2-D slice, got shape {first.shape}")
    vol = np.empty((len(files),) + first.shape, dtype=first.dtype)
    vol[0] = first
    for i, f in enumerate(files[1:], start=1):
        try:
            img = tifffile.imread(f)
        except Exception as exc:
            raise ValueError(f"{f}: cannot read slice ({type(exc).__name__}: {exc})") from exc
        if img.shape != first.shape or img.dtype != first.dtype:
            raise ValueError(
                f"{f}: slice has shape {img.shape} and dtype {img.dtype}, but {files[0].name} has "
                f"{first.shape} and {first.dtype}; all slices in {folder} must match"
            )
        vol[i] = img
    return vol


def _read_raw(path: Path, shape, dtype, order, mmap) -> np.ndarray:
    if shape is None or dtype is None:
        raise ValueError(f"{path}: a raw volume needs its shape and dtype (data.raw.shape, data.raw.dtype)")
    shape = tuple(int(s) for s in shape)
    if len(shape) != 3 or min(shape) <= 0:
        raise ValueError(f"{path}: raw shape must be 3 positive ints (planes, rows, columns), got {shape}")
    try:
        dtype = np.dtype(dtype)
    except TypeError as exc:
        raise ValueError(f"{path}: {dtype!r} is not a NumPy dtype") from exc
    expected = int(np.prod(shape)) * dtype.itemsize
    size = path.stat().st_size
    if size != expected:
        raise ValueError(
            f"{path}: file has {size} bytes but shape {shape} of {dtype} needs {expected}; check data.raw.shape and dtype"
        )
    if mmap:
        return np.memmap(path, dtype=dtype, mode="r", shape=shape, order=order)
    return np.fromfile(path, dtype=dtype).reshape(shape, order=order)


def _read_mat(path: Path, key):
    from scipy.io import loadmat

    data = {k: v for k, v in loadmat(path).items() if not k.startswith("__")}
    if key is not None:
        if key not in data:
            raise ValueError(f"{path}: no variable {key!r}; it holds {sorted(data)}")
        return data[key]
    vols = [k for k, v in data.items() if isinstance(v, np.ndarray) and v.ndim == 3]
    if len(vols) != 1:
        raise ValueError(f"{path}: expected exactly one 3-D array, found {vols or 'none'} among {sorted(data)}; name one")
    return data[vols[0]]
