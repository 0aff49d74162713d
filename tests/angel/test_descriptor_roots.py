"""A coordinator reads data files only inside the folders it was told (``angel up --data-root``)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from angel.descriptor import loads
from angel.exceptions import DescriptorError
from mammoth_core.data.edges import make_edges
from mammoth_core.data.npz import save_npz

TEXT = "data:\n  d: {path: PATH}\nstages:\n  s: {kind: plain, data: d, hidden: [2]}\n"


def _desc(path: str) -> str:
    return TEXT.replace("PATH", path)


def test_files_inside_the_roots_load(tmp_path: Path) -> None:
    root = tmp_path / "data"
    root.mkdir()
    save_npz(make_edges(20, 20), root / "e.npz")
    loaded = loads(_desc("e.npz"), base_dir=root, data_roots=(root,))
    assert loaded.data["d"].n_train == 20


@pytest.mark.parametrize("make", ["absolute", "dotdot", "symlink"])
def test_files_outside_are_refused_before_they_are_opened(tmp_path: Path, make: str) -> None:
    root, outside = tmp_path / "data", tmp_path / "secret"
    root.mkdir()
    outside.mkdir()
    save_npz(make_edges(20, 20), outside / "e.npz")
    path = {"absolute": str(outside / "e.npz"), "dotdot": "../secret/e.npz", "symlink": "link.npz"}[make]
    if make == "symlink":
        os.symlink(outside / "e.npz", root / "link.npz")
    with pytest.raises(DescriptorError) as e:
        loads(_desc(path), base_dir=root, data_roots=(root,))
    (p,) = e.value.problems
    assert p.path == "data.d.path" and "outside the folders" in p.message and "--data-root" in p.message
    # and a file that does not exist outside the roots is refused the same way: nothing leaks
    with pytest.raises(DescriptorError) as e2:
        loads(_desc("/nonexistent/x.npz"), base_dir=root, data_roots=(root,))
    assert "outside the folders" in e2.value.problems[0].message
