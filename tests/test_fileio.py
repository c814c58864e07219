"""The one atomic-write helper (fieldcal/fileio.py): all or nothing, never a partial file."""

import os

import pytest

from fieldcal.errors import InputError
from fieldcal.fileio import atomic_write


def test_a_failed_write_leaves_the_old_file_and_no_temp(tmp_path):
    target = tmp_path / "report.sig.json"
    atomic_write(target, b"old")

    def half_then_fail(fh):
        fh.write(b"new and half")
        raise RuntimeError("killed while writing")

    with pytest.raises(RuntimeError):
        atomic_write(target, half_then_fail)
    assert target.read_bytes() == b"old"
    assert sorted(os.listdir(tmp_path)) == ["report.sig.json"]


def test_a_new_file_is_complete_or_absent(tmp_path):
    target = tmp_path / "new.yaml"
    with pytest.raises(RuntimeError):
        atomic_write(target, lambda fh: (_ for _ in ()).throw(RuntimeError("disk full")))
    assert os.listdir(tmp_path) == []
    assert atomic_write(target, b"ok") == target and target.read_bytes() == b"ok"


def test_an_unwritable_folder_is_a_clear_input_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_bytes(b"")
    with pytest.raises(InputError) as exc:
        atomic_write(blocker / "sub" / "x.txt", b"x")  # a file where the folder should be
    assert "cannot write to the folder" in exc.value.message and "x.txt" in exc.value.context
