"""Atomic output folder and file writes."""

import os

import pytest

from insproc.errors import InsprocError
from insproc.fileio import atomic_file
from insproc.writers.atomic import output_dir, prepare_output_dir


def _siblings(path):
    return sorted(p.name for p in path.parent.iterdir())


def test_interrupted_write_leaves_no_final_files(tmp_path):
    out = tmp_path / "run"
    for exc in (RuntimeError("crash"), KeyboardInterrupt()):
        with pytest.raises(type(exc)):
            with output_dir(out) as tmp:
                (tmp / "solution.csv").write_text("half")
                raise exc
        assert not out.exists()
        assert _siblings(out) == []  # temporary folder removed too


def test_success_moves_everything_into_place(tmp_path):
    out = tmp_path / "sub" / "run"
    with output_dir(out) as tmp:
        assert tmp != out and tmp.parent == out.parent
        (tmp / "a.txt").write_text("A")
        assert not out.exists()  # nothing under the final name before the end
    assert (out / "a.txt").read_text() == "A"
    assert _siblings(out) == ["run"]
    assert os.stat(out).st_mode & 0o055  # normal permissions, not mkdtemp's private 0700


def test_existing_folder_refused_without_force(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "old.csv").write_text("old")
    with pytest.raises(InsprocError, match="--force"):
        prepare_output_dir(out)
    with pytest.raises(InsprocError, match="--force"):
        with output_dir(out) as tmp:
            (tmp / "new.csv").write_text("new")
    assert (out / "old.csv").read_text() == "old"
    # an empty existing folder is fine
    empty = tmp_path / "empty"
    empty.mkdir()
    with output_dir(empty) as tmp:
        (tmp / "x").write_text("x")
    assert (empty / "x").exists()


def test_force_replaces_and_interrupted_force_keeps_old(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "old.csv").write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with output_dir(out, force=True) as tmp:
            (tmp / "new.csv").write_text("new")
            raise KeyboardInterrupt
    assert sorted(p.name for p in out.iterdir()) == ["old.csv"]
    with output_dir(out, force=True) as tmp:
        (tmp / "new.csv").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["new.csv"]
    assert _siblings(out) == ["run"]


def test_file_not_a_folder_refused(tmp_path):
    f = tmp_path / "run"
    f.write_text("x")
    with pytest.raises(InsprocError, match="not a folder"):
        prepare_output_dir(f, force=True)


def test_atomic_file(tmp_path):
    target = tmp_path / "report.html"
    target.write_text("old")
    with pytest.raises(ValueError):
        with atomic_file(target) as tmp:
            tmp.write_text("partial")
            raise ValueError
    assert target.read_text() == "old"
    assert _siblings(target) == ["report.html"]
    with atomic_file(target) as tmp:
        tmp.write_text("new")
    assert target.read_text() == "new"
    assert os.stat(target).st_mode & 0o044  # readable by others like a normal file
