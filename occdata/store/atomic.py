"""Crash-safe file operations: atomic writes and directory publishing, checksums, staging names.

A reader of a store must see either the old state or the new one. Everything the store publishes goes through
one of two primitives:

* :func:`atomic_write_bytes` — write a temporary file beside the target, fsync it, ``os.replace`` it over the
  target, fsync the directory;
* :func:`publish_dir` — fsync a fully written staging directory, then ``os.rename`` it to its final name
  (refused if that name exists), then fsync the parent.

Both rely on POSIX rename being atomic within one file system: staging folders always live inside the store.
Staged parts (:mod:`occdata.store.parts`) are staging folders too (``.staging-scratch-*`` in the store's
folder, ``.staging-label-*`` in a part's), published by the same rename.
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import shutil
from pathlib import Path

from occdata.errors import StoreError

STAGING_PREFIX = ".staging-"
TRASH_PREFIX = ".trash-"
TEMP_PREFIX = ".tmp-"
SCRATCH_PREFIX = STAGING_PREFIX + "scratch-"
"""Staged frames parts: ``STORE/.staging-scratch-<part>-<pid>-<random>`` (:mod:`occdata.store.parts`)."""


def staging_name(what: str) -> str:
    """A fresh hidden name for a staging folder of ``what`` (unique per process and call)."""
    return f"{STAGING_PREFIX}{what}-{os.getpid()}-{secrets.token_hex(4)}"


def fsync_dir(path: str | Path) -> None:
    """fsync a directory, so that renames and new entries in it survive a crash (no-op where unsupported)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def fsync_file(path: str | Path) -> None:
    """fsync one file's data to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(root: str | Path) -> None:
    """fsync every file and folder under ``root`` (and ``root`` itself), deepest first."""
    for dirpath, _dirnames, filenames in os.walk(root, topdown=False):
        for name in filenames:
            fsync_file(os.path.join(dirpath, name))
        fsync_dir(dirpath)


def atomic_write_bytes(path: str | Path, data: bytes, durable: bool = True) -> None:
    """Replace ``path`` by ``data`` atomically: a reader sees the old content or the new, never a part.

    Parameters
    ----------
    path
        Target file; its folder must exist.
    data
        The new content.
    durable
        fsync the file and its folder (the default; only tests on throw-away data should turn it off).
    """
    path = Path(path)
    tmp = path.with_name(f"{TEMP_PREFIX}{path.name}-{os.getpid()}-{secrets.token_hex(4)}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            if durable:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if durable:
        fsync_dir(path.parent)


def atomic_write_json(path: str | Path, obj, durable: bool = True) -> None:
    """:func:`atomic_write_bytes` of ``obj`` as indented, key-sorted JSON (UTF-8, final newline)."""
    text = json.dumps(obj, indent=1, sort_keys=True, allow_nan=False) + "\n"
    atomic_write_bytes(path, text.encode("utf-8"), durable=durable)


def atomic_symlink(target: str, link: str | Path) -> None:
    """Point the symbolic link ``link`` at ``target`` atomically (create a temporary link, rename it over)."""
    link = Path(link)
    tmp = link.with_name(f"{TEMP_PREFIX}{link.name}-{os.getpid()}-{secrets.token_hex(4)}")
    os.symlink(target, tmp)
    try:
        os.replace(tmp, link)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def publish_dir(staging: str | Path, final: str | Path, durable: bool = True) -> None:
    """Make a fully written staging folder visible under its final name, atomically.

    Raises
    ------
    StoreError
        ``final`` exists already (another writer published it first, or it was published before).
    """
    staging, final = Path(staging), Path(final)
    if durable:
        fsync_tree(staging)
    if final.exists():
        raise StoreError(f"cannot publish {final}: it exists already (published before, or by another writer)")
    try:
        os.rename(staging, final)  # a directory onto an existing non-empty one fails: never replaces
    except OSError as e:
        raise StoreError(f"cannot publish {staging} as {final}: {e.strerror}") from None
    if durable:
        fsync_dir(final.parent)


def remove_tree(path: str | Path) -> None:
    """Delete a folder so that it never appears half-deleted under its own name.

    The folder is first renamed to a hidden trash name beside it, then removed; a crash in between leaves
    only a ``.trash-*`` folder, which writers clean up.
    """
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        return
    if path.is_symlink() or path.is_file():
        path.unlink()
        return
    trash = path.with_name(f"{TRASH_PREFIX}{path.name}-{os.getpid()}-{secrets.token_hex(4)}")
    os.rename(path, trash)
    shutil.rmtree(trash, ignore_errors=True)


def remove_leftovers(folder: str | Path) -> list[str]:
    """Remove staging, trash and temporary entries (names starting ``.staging-``, ``.trash-``, ``.tmp-``).

    Only a writer holding the store's lock may call this: the leftovers are from crashed writers.

    Returns
    -------
    The names removed.
    """
    folder = Path(folder)
    removed: list[str] = []
    if not folder.is_dir():
        return removed
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith((STAGING_PREFIX, TRASH_PREFIX, TEMP_PREFIX)):
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                entry.unlink(missing_ok=True)
            removed.append(entry.name)
    return removed


def sha256_file(path: str | Path, block: int = 1 << 20) -> str:
    """Hex sha256 of a file's content."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return h.hexdigest()


def file_digest(path: str | Path) -> dict:
    """``{"sha256": hex, "bytes": size}`` of one file: how part descriptions and the manifest list a file."""
    return {"sha256": sha256_file(path), "bytes": Path(path).stat().st_size}


def file_digests(root: str | Path, exclude: tuple[str, ...] = ()) -> dict[str, dict]:
    """sha256 and size of every file under ``root``.

    Parameters
    ----------
    root
        The folder.
    exclude
        Relative paths (POSIX) to leave out, e.g. the file that will hold these digests.

    Returns
    -------
    ``{relative POSIX path: {"sha256": hex, "bytes": size}}``, sorted by path.
    """
    root = Path(root)
    out: dict[str, dict] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        for name in sorted(filenames):
            p = Path(dirpath) / name
            rel = p.relative_to(root).as_posix()
            if rel in exclude:
                continue
            out[rel] = file_digest(p)
    return dict(sorted(out.items()))
