"""A run folder is written whole and only into real folders (issue 23): the publish
step (stage, swap), folder checks for shards/, figures and the cache, and output paths
checked before any work."""

from __future__ import annotations

import os

import _untrusted_cases as cases
import pytest
from typer.testing import CliRunner

from cddopt.cli import app
from cddopt.study import fsio

FOLDER_CASES = [c for c in cases.CASES if c.name.startswith(("run --shard", "run: tables",
                                                             "report --figures",
                                                             "report --html"))]


@pytest.mark.parametrize("case", FOLDER_CASES, ids=[c.name for c in FOLDER_CASES])
def test_planted_folders_and_targets(case, tmp_path, monkeypatch):
    base = cases.tiny_copy(tmp_path / "t")
    if case.subprocess:
        out, problems = cases.run_case(case, base)
        code, text = out.code, out.stdout + out.stderr
    else:
        monkeypatch.chdir(base)
        res = CliRunner().invoke(app, case.setup(base))
        code, text = res.exit_code, res.output
        problems = case.check(base) if case.check else ""
    assert code == case.expected, text
    assert not problems, problems


def _folder(tmp_path):
    run = tmp_path / "run"
    (run / "shards").mkdir(parents=True)
    (run / "results.h5").write_bytes(b"old results")
    (run / "tables.json").write_text("old tables")
    (run / "report.html").write_text("old page")
    (run / "shards" / "shard-1-of-2.h5").write_bytes(b"shard")
    return run


def test_publish_replaces_the_files_and_keeps_the_rest(tmp_path):
    run = _folder(tmp_path)
    lock = os.open(run / fsio.LOCK_NAME, os.O_CREAT | os.O_RDWR)
    inode = os.fstat(lock).st_ino
    fsio.publish_folder(run, {"results.h5": b"new results", "tables.json": "new tables"},
                        durable=False)
    assert (run / "results.h5").read_bytes() == b"new results"
    assert (run / "tables.json").read_text() == "new tables"
    assert (run / "report.html").read_text() == "old page"  # carried
    assert (run / "shards" / "shard-1-of-2.h5").read_bytes() == b"shard"
    assert os.stat(run / fsio.LOCK_NAME).st_ino == inode  # the lock held is the folder's
    os.close(lock)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no stage left


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "two renames"])
def test_a_failing_publish_leaves_the_old_folder(tmp_path, monkeypatch, exchange):
    """The third file cannot be written (disk full): the folder is the old one, whole,
    and no staging folder is left; with or without an atomic exchange."""
    run = _folder(tmp_path)
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    if not exchange:
        monkeypatch.setattr(fsio, "_exchange", lambda a, b: False)
    real = fsio.atomic_write
    calls = []

    def full(path, data, **kw):
        calls.append(path)
        if len(calls) == 3:
            raise OSError(28, "No space left on device", str(path))
        return real(path, data, **kw)

    monkeypatch.setattr(fsio, "atomic_write", full)
    with pytest.raises(OSError, match="No space"):
        fsio.publish_folder(run, {"results.h5": b"new", "tables.json": "new", "a.csv": "new"},
                            durable=False)
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    monkeypatch.setattr(fsio, "atomic_write", real)
    fsio.publish_folder(run, {"results.h5": b"new"}, durable=False)
    assert (run / "results.h5").read_bytes() == b"new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_a_planted_target_is_refused_before_anything_changes(tmp_path):
    run = _folder(tmp_path)
    victim = tmp_path / "victim"
    victim.write_text("victim")
    (run / "tables.json").unlink()
    (run / "tables.json").symlink_to(victim)
    with pytest.raises(fsio.OutputRefused, match="tables.json: it is a symbolic link"):
        fsio.publish_folder(run, {"results.h5": b"new", "tables.json": "new"})
    assert (run / "results.h5").read_bytes() == b"old results"
    assert victim.read_text() == "victim"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "victim"]


def test_a_killed_publish_leaves_a_stage_the_next_one_removes(tmp_path):
    run = _folder(tmp_path)
    dead = tmp_path / f".run~{fsio.HOST}~999999999~{'0' * 16}.tmp"  # a pid that cannot exist
    dead.mkdir()
    (dead / "results.h5").write_bytes(b"half")
    fsio.publish_folder(run, {"results.h5": b"new"}, durable=False)
    assert not dead.exists()
    assert (run / "results.h5").read_bytes() == b"new"


def test_make_folder_refuses_symlinks_below_the_root(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    root = tmp_path / "root"
    root.mkdir()
    (root / "a").symlink_to(outside)
    with pytest.raises(fsio.OutputRefused, match="a symbolic link"):
        fsio.make_folder(root / "a" / "b", root)
    assert list(outside.iterdir()) == []
    assert fsio.make_folder(root / "c" / "d", root).is_dir()
    with pytest.raises(fsio.OutputRefused, match="not inside"):
        fsio.make_folder(tmp_path / "elsewhere", root)
    (root / "file").write_text("x")
    with pytest.raises(fsio.OutputRefused, match="not a regular file|a folder|regular"):
        fsio.make_folder(root / "file", root)
