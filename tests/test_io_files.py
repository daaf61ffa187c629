import os
import stat

import numpy as np
import pytest

from mbgen.io.files import atomic_write, atomic_write_text, read_npz, save_npy, write_npz


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def test_files_follow_the_users_umask(tmp_path, umask_022):
    # mkstemp made every output 0600, so collaborators sharing a run folder could not read it
    p = atomic_write_text(tmp_path / "a.txt", "x")
    q = save_npy(tmp_path / "b.npy", np.arange(3))
    r = write_npz(tmp_path / "c.npz", {"x": np.arange(2)}, {"format": "t", "version": 1})
    for path in (p, q, r):
        assert stat.S_IMODE(path.stat().st_mode) == 0o644
    os.umask(0o077)
    assert stat.S_IMODE(atomic_write_text(tmp_path / "d.txt", "x").stat().st_mode) == 0o600


def test_failed_write_leaves_nothing(tmp_path):
    def boom(tmp):
        open(tmp, "w").write("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        atomic_write(tmp_path / "out.txt", boom)
    assert list(tmp_path.iterdir()) == []


def test_npz_round_trip_and_clear_errors(tmp_path):
    path = write_npz(tmp_path / "x.npz", {"a": np.ones(2)}, {"format": "f", "version": 1})
    arrays, header = read_npz(path, "f", 1, "thing")
    assert header["version"] == 1 and np.all(arrays["a"] == 1)
    with pytest.raises(ValueError, match="x.npz: format 'f' is not 'g'"):
        read_npz(path, "g", 1, "thing")
    (tmp_path / "bad.npz").write_text("garbage")
    with pytest.raises(ValueError, match="bad.npz: not a readable thing file"):
        read_npz(tmp_path / "bad.npz", "f", 1, "thing")
