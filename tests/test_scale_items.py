"""Items, atomic results and the manifest of vinejax.scale (no Ray needed)."""

from __future__ import annotations

import json

import pytest

from vinejax.errors import InputError
from vinejax.jsonio import write_atomic
from vinejax.scale.items import ERRORS, MANIFEST, Item, Manifest, collect_items, remove_stale_temporaries


def test_folder_and_list_file(tmp_path):
    d = tmp_path / "imgs"
    d.mkdir()
    for name in ("b.png", "a.jpg", "a_features.png", "x_info.json", "notes.txt"):
        (d / name).write_bytes(b"")
    assert [i.name for i in collect_items(d, "image")] == ["a", "b"]
    lst = tmp_path / "list.txt"
    lst.write_text("# header\nimgs/b.png\n\nimgs/missing.png\nimgs/b.png\n")
    items = collect_items(lst, "image")
    assert [i.name for i in items] == ["b", "missing"]          # the duplicate line counts once
    assert items[1].path == str((d / "missing.png").resolve())  # kept: it fails as one error line


def test_same_name_twice_and_nothing_found(tmp_path):
    for sub in ("p", "q"):
        (tmp_path / sub).mkdir()
        (tmp_path / sub / "a.png").write_bytes(b"")
    (tmp_path / "l.txt").write_text("p/a.png\nq/a.png\n")
    with pytest.raises(InputError, match="same name"):
        collect_items(tmp_path / "l.txt", "image")
    with pytest.raises(InputError, match="no features JSON"):
        collect_items(tmp_path / "p", "features")   # no JSON there
    with pytest.raises(InputError, match="no such"):
        collect_items(tmp_path / "nope", "image")


def test_write_atomic_replaces_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "r.json"
    write_atomic(target, "1")
    write_atomic(target, "2")
    assert target.read_text() == "2" and sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]
    (tmp_path / ".r.json.dead.tmp").write_text("half")      # what a killed writer leaves
    assert remove_stale_temporaries(tmp_path) == 1 and not (tmp_path / ".r.json.dead.tmp").exists()


def test_manifest_resumes_and_ignores_a_torn_line(tmp_path):
    a, b = Item(str(tmp_path / "a.png"), "a"), Item(str(tmp_path / "b.png"), "b")
    m = Manifest(tmp_path)
    write_atomic(tmp_path / "a.json", "{}")
    m.record([{"name": "a", "path": a.path, "status": "done"},
              {"name": "b", "path": b.path, "status": "failed", "error": "not an image"}])
    with open(tmp_path / MANIFEST, "a") as f:
        f.write('{"name": "c", "pa')                         # a crash mid-line
    again = Manifest(tmp_path)
    assert again.finished(a) and again.finished(b) and not again.finished(b, retry_failed=True)
    assert "c" not in again.entries
    assert (tmp_path / ERRORS).read_text() == f"{b.path}: not an image\n"
    (tmp_path / "a.json").unlink()                            # a result that vanished is redone
    assert not Manifest(tmp_path).finished(a)
    assert json.loads((tmp_path / MANIFEST).read_text().splitlines()[0])["name"] == "a"
