"""Object storage behind one interface (platform.md S2): namespaces public, private, uploads.

``LocalStorage`` keeps objects under ``ROOT/<namespace>/<key>``; puts are streamed to a
temporary file beside the target and renamed into place, so a reader never sees a partial
object.  The web process serves only ``public`` (G1); ``private`` holds ground truth and is
read by workers only.  ``s3://bucket/prefix`` URLs are recognised but not implemented yet
(``make_storage`` says so instead of failing later).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path, PurePosixPath
from typing import BinaryIO, Protocol

NAMESPACES = ("public", "private", "uploads")
CHUNK = 8 * 2**20


class StorageError(OSError):
    """An infrastructure failure of the storage (retried by workers, L5)."""


class Storage(Protocol):
    def put(self, namespace: str, key: str, stream: BinaryIO) -> int: ...
    def put_file(self, namespace: str, key: str, path: str | os.PathLike[str]) -> int: ...
    def open(self, namespace: str, key: str) -> BinaryIO: ...
    def get_file(self, namespace: str, key: str, dest: str | os.PathLike[str]) -> Path: ...
    def exists(self, namespace: str, key: str) -> bool: ...
    def delete(self, namespace: str, key: str) -> bool: ...
    def list(self, namespace: str, prefix: str = "") -> Iterator[str]: ...


def check_key(namespace: str, key: str) -> PurePosixPath:
    """A relative key without ``..``, backslashes or empty parts, in a known namespace."""
    if namespace not in NAMESPACES:
        raise ValueError(f"unknown storage namespace {namespace!r}")
    p = PurePosixPath(key)
    if (not key or "\\" in key or p.is_absolute() or any(part in ("", ".", "..")
                                                         for part in key.split("/"))):
        raise ValueError(f"invalid storage key {key!r}")
    return p


class LocalStorage:
    """Storage in a local (or shared network) directory."""

    def __init__(self, root: str | os.PathLike[str]):
        self.root = Path(root)

    def _path(self, namespace: str, key: str) -> Path:
        return self.root / namespace / check_key(namespace, key)

    def put(self, namespace: str, key: str, stream: BinaryIO) -> int:
        target = self._path(namespace, key)
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".put-")
        n = 0
        try:
            with os.fdopen(fd, "wb") as out:
                while chunk := stream.read(CHUNK):
                    out.write(chunk)
                    n += len(chunk)
                out.flush()
                os.fsync(out.fileno())
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return n

    def put_file(self, namespace: str, key: str, path: str | os.PathLike[str]) -> int:
        with open(path, "rb") as f:
            return self.put(namespace, key, f)

    def open(self, namespace: str, key: str) -> BinaryIO:
        try:
            return open(self._path(namespace, key), "rb")
        except FileNotFoundError:
            raise
        except OSError as exc:
            raise StorageError(str(exc)) from exc

    def get_file(self, namespace: str, key: str, dest: str | os.PathLike[str]) -> Path:
        dest_p = Path(dest)
        dest_p.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest_p.with_name(dest_p.name + f".{os.getpid()}.part")
        with self.open(namespace, key) as src, open(tmp, "wb") as out:
            shutil.copyfileobj(src, out, CHUNK)
        os.replace(tmp, dest_p)
        return dest_p

    def exists(self, namespace: str, key: str) -> bool:
        return self._path(namespace, key).is_file()

    def delete(self, namespace: str, key: str) -> bool:
        p = self._path(namespace, key)
        try:
            p.unlink()
            return True
        except FileNotFoundError:
            return False

    def list(self, namespace: str, prefix: str = "") -> Iterator[str]:
        base = self.root / namespace
        if namespace not in NAMESPACES:
            raise ValueError(f"unknown storage namespace {namespace!r}")
        if not base.is_dir():
            return
        for p in sorted(base.rglob("*")):
            if p.is_file() and not p.name.startswith(".put-"):
                key = p.relative_to(base).as_posix()
                if key.startswith(prefix):
                    yield key


def make_storage(url: str) -> Storage:
    """Storage for ``FEATBENCH_STORAGE_URL``: a directory (or ``file://``) or ``s3://``."""
    if url.startswith("s3://"):
        raise NotImplementedError(
            "S3-compatible storage is not implemented yet; use a shared directory "
            "(FEATBENCH_STORAGE_URL=/mnt/featbench) for multi-host deployments")
    if url.startswith("file://"):
        url = url[len("file://"):]
    return LocalStorage(url)
