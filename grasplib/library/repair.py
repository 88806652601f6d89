"""``grasplib repair``: put right what a crash or a hand edit can leave, never touching live records.

What it fixes (each step is reported):

- a folder left by an ``init`` interrupted before the library existed (only empty ``segments/``,
  ``index/`` and the lock file; or a hidden ``.<name>.tmp-init-*`` sibling): the library is created;
- debris of interrupted commits (``.tmp-*`` files, segment or index files the manifest does not list):
  deleted, as the next writer would;
- manifest counters a writer relies on (``next_segment`` not above the highest listed segment, ``commit``
  below the commit an index file was written at): raised, so no later commit can overwrite live data;
- index artefacts whose checksum fails or whose file is missing: dropped from the manifest (an index is
  derived data: ``grasplib index build`` makes it again).

A damaged *segment* holds records that exist nowhere else: repair names it and refuses (restore the file
from a backup).
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

from ..errors import ChecksumError, LibraryError
from .checksum import verify_file
from .lock import WriterLock
from .manifest import INDEX_COMMIT_RE, parse_manifest, segment_number, write_manifest
from .schema import LOCK_NAME, MANIFEST_NAME

log = logging.getLogger(__name__)


def repair_library(path) -> list[str]:
    """Repair the library at ``path`` (see the module docstring); returns what was done, one line each.

    Raises
    ------
    LibraryError
        ``path`` is not a library and not an init leftover; the manifest is malformed in a way repair
        cannot fix safely; or a segment is damaged.
    """
    from .store import Library, is_init_leftover, remove_dead_init_dirs

    root = Path(path)
    done = [f"removed interrupted init folder {p}" for p in remove_dead_init_dirs(root)]
    if not (root / MANIFEST_NAME).exists():
        if root.is_dir() and not is_init_leftover(root):
            raise LibraryError("not a library and not left over from an interrupted `grasplib init` "
                               "(it holds other files): nothing repaired", path=str(root))
        Library.create(root)
        return done + [f"created the library (an interrupted init had left {root})"]
    lock = WriterLock(root / LOCK_NAME, root)
    lock.acquire(0.0)
    try:
        done += _fix_manifest(root)
    finally:
        lock.release()
    lib = Library.open(root)
    before = _files(root)
    with lib.writer():  # opening a writer deletes the debris of interrupted commits
        pass
    done += [f"removed unreferenced file {f}" for f in sorted(before - _files(root))]
    return done


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}


def _fix_manifest(root: Path) -> list[str]:
    mpath = root / MANIFEST_NAME
    try:
        d = json.loads(mpath.read_bytes())
    except (OSError, ValueError) as e:
        raise LibraryError(f"manifest is not readable JSON ({e}); repair cannot rebuild it", path=str(mpath)) from None
    if not isinstance(d, dict):
        raise LibraryError("manifest is not a JSON object; repair cannot rebuild it", path=str(mpath))
    done = []
    segs = d.get("segments") if isinstance(d.get("segments"), list) else []
    numbers = [segment_number(s["file"]) for s in segs if isinstance(s, dict) and isinstance(s.get("file"), str)
               and s["file"].startswith("segments/seg-")]
    nxt = d.get("next_segment")
    if numbers and (not isinstance(nxt, int) or isinstance(nxt, bool) or nxt <= max(numbers)):
        d["next_segment"] = max(numbers) + 1
        done.append(f"next_segment {nxt!r} -> {d['next_segment']} (above every listed segment)")
    elif not isinstance(nxt, int) or isinstance(nxt, bool) or nxt < 1:
        d["next_segment"] = 1
        done.append(f"next_segment {nxt!r} -> 1")
    indices = d.get("indices") if isinstance(d.get("indices"), dict) else {}
    commits = [int(c.group(1)) for e in indices.values() if isinstance(e, dict) and isinstance(e.get("file"), str)
               for c in [INDEX_COMMIT_RE.search(e["file"])] if c]
    com = d.get("commit")
    if commits and (not isinstance(com, int) or isinstance(com, bool) or com < max(commits)):
        d["commit"] = max(commits)
        done.append(f"commit {com!r} -> {d['commit']} (not below any index file's commit)")
    for name, e in list(indices.items()):
        if not isinstance(e, dict) or not isinstance(e.get("file"), str):
            continue
        p = root / e["file"]
        try:
            verify_file(p, e, use_cache=False)
        except (ChecksumError, FileNotFoundError) as err:
            del indices[name]
            why = "missing" if isinstance(err, FileNotFoundError) else "damaged"
            done.append(f"dropped {why} index artefact {name!r} ({e['file']}): run `grasplib index build`")
    m = parse_manifest(json.dumps(d), mpath, allow_older=True)  # anything else wrong: refuse, unchanged
    for s in m.segments:
        try:
            verify_file(root / s["file"], s, use_cache=False)
        except FileNotFoundError:
            raise LibraryError(f"segment {s['file']} is missing: its records exist nowhere else; restore it "
                               f"from a backup", path=str(root / s["file"])) from None
        except ChecksumError as e:
            raise LibraryError(f"{e.message}; its records exist nowhere else: restore it from a backup",
                               path=e.path) from None
    if done:
        m.commit += 1
        from .writer import _checkpoint

        write_manifest(root, m, checkpoint=_checkpoint)
    return done
