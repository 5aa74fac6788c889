import os
import stat

import pytest

from vivla.atomic import atomic_directory, atomic_file, write_bytes_atomic, write_json_atomic


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_written_files_get_the_umask_mode_not_mkstemps_0600(tmp_path):
    want = 0o666 & ~_umask()
    if want == 0o600:
        pytest.skip("under this umask mkstemp's 0600 is the right mode: nothing to tell apart")
    assert mode(write_bytes_atomic(tmp_path / "a.bin", b"x")) == want
    assert mode(write_json_atomic(tmp_path / "sub" / "b.json", {"k": 1})) == want
    with atomic_file(tmp_path / "c.mp4", suffix=".mp4") as tmp:
        assert tmp.suffix == ".mp4" and tmp.parent == tmp_path
        tmp.write_bytes(b"video")
    assert mode(tmp_path / "c.mp4") == want and (tmp_path / "c.mp4").read_bytes() == b"video"


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = write_bytes_atomic(tmp_path / "a.txt", b"old")
    with pytest.raises(RuntimeError), atomic_file(path) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("encoder died")
    assert path.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_atomic_directory_swaps_on_success_and_keeps_the_old_tree_on_failure(tmp_path):
    out = tmp_path / "store"
    with atomic_directory(out) as tmp:
        (tmp / "f").write_text("one")
    with pytest.raises(KeyboardInterrupt), atomic_directory(out) as tmp:
        (tmp / "f").write_text("two")
        raise KeyboardInterrupt
    assert (out / "f").read_text() == "one"
    with atomic_directory(out) as tmp:
        (tmp / "g").write_text("three")
    assert sorted(p.name for p in out.iterdir()) == ["g"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["store"]
