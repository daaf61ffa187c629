"""Reading volumes: files whose values are not real numbers fail with the file and the problem named."""

import numpy as np
import pytest
import tifffile
from scipy.io import savemat

from mbgen.io.volumes import check_numeric, read_npy, read_volume


def test_a_plain_volume_reads_back(tmp_path):
    vol = np.arange(4 * 5 * 6, dtype=np.uint16).reshape(4, 5, 6)
    np.save(tmp_path / "v.npy", vol)
    tifffile.imwrite(tmp_path / "v.tif", vol, photometric="minisblack")
    np.testing.assert_array_equal(read_volume(tmp_path / "v.npy"), vol)
    np.testing.assert_array_equal(read_volume(tmp_path / "v.tif"), vol)


@pytest.mark.parametrize("values, words", [
    (np.full((4, 5, 6), "grain"), "holds text"),
    (np.ones((4, 5, 6), np.complex128), "holds complex numbers"),
])
def test_npy_of_odd_dtype(tmp_path, values, words):
    np.save(tmp_path / "odd.npy", values)
    with pytest.raises(ValueError, match=f"odd.npy: {words} .*real numbers"):
        read_volume(tmp_path / "odd.npy")


def test_object_npy_names_the_file_and_is_not_unpickled(tmp_path):
    np.save(tmp_path / "objects.npy", np.array([{"a": 1}, None], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match="objects.npy: holds Python objects"):
        read_npy(tmp_path / "objects.npy")
    with pytest.raises(ValueError, match="objects.npy: holds Python objects"):
        read_volume(tmp_path / "objects.npy")


def test_complex_tif_and_text_mat(tmp_path):
    tifffile.imwrite(tmp_path / "c.tif", np.ones((3, 4, 5), np.complex64), photometric="minisblack")
    with pytest.raises(ValueError, match="c.tif: holds complex numbers"):
        read_volume(tmp_path / "c.tif")
    savemat(tmp_path / "t.mat", {"vol": np.full((3, 4, 5), "x")})
    with pytest.raises(ValueError, match="t.mat"):
        read_volume(tmp_path / "t.mat")


def test_truncated_npy_names_the_file(tmp_path):
    np.save(tmp_path / "cut.npy", np.zeros((8, 8, 8)))
    (tmp_path / "cut.npy").write_bytes((tmp_path / "cut.npy").read_bytes()[:200])
    with pytest.raises(ValueError, match="cut.npy: unreadable or truncated"):
        read_volume(tmp_path / "cut.npy", mmap=False)


def test_check_numeric_accepts_real_numbers():
    for dtype in (bool, np.uint8, np.int32, np.float32):
        check_numeric(np.zeros(3, dtype))
    with pytest.raises(ValueError, match="scan: holds dates"):
        check_numeric(np.array(["2026-12-16"], dtype="datetime64[D]"), "scan")
