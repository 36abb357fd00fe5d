"""The storage contract (S2) on LocalStorage."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from app.storage import LocalStorage, make_storage


@pytest.fixture
def storage(tmp_path: Path) -> LocalStorage:
    return LocalStorage(tmp_path / "store")


def test_put_get_list_delete(storage: LocalStorage, tmp_path: Path) -> None:
    data = bytes(range(256)) * 1000
    assert storage.put("uploads", "a/b.zip", io.BytesIO(data)) == len(data)
    assert storage.exists("uploads", "a/b.zip")
    assert not storage.exists("public", "a/b.zip")  # namespaces are separate
    with storage.open("uploads", "a/b.zip") as f:
        assert f.read() == data
    assert storage.get_file("uploads", "a/b.zip", tmp_path / "out.bin").read_bytes() == data
    storage.put("uploads", "a/c.zip", io.BytesIO(b"x"))
    assert list(storage.list("uploads", "a/")) == ["a/b.zip", "a/c.zip"]
    assert storage.delete("uploads", "a/b.zip") is True
    assert storage.delete("uploads", "a/b.zip") is False
    assert list(storage.list("uploads")) == ["a/c.zip"]


def test_failed_put_leaves_nothing(storage: LocalStorage) -> None:
    class Broken(io.RawIOBase):
        def __init__(self) -> None:
            self.n = 0

        def read(self, size: int = -1) -> bytes:
            self.n += 1
            if self.n > 2:
                raise OSError("connection reset")
            return b"y" * 1024

    with pytest.raises(OSError, match="connection reset"):
        storage.put("uploads", "k.zip", Broken())  # type: ignore[arg-type]
    assert not storage.exists("uploads", "k.zip")
    assert list(storage.list("uploads")) == []
    assert [p.name for p in (storage.root / "uploads").iterdir()] == []


@pytest.mark.parametrize("key", ["../x", "/etc/passwd", "a/../../x", "a\\b", "", "a//b"])
def test_keys_cannot_escape(storage: LocalStorage, key: str) -> None:
    with pytest.raises(ValueError, match="invalid storage key"):
        storage.put("public", key, io.BytesIO(b""))


def test_unknown_namespace(storage: LocalStorage) -> None:
    with pytest.raises(ValueError, match="namespace"):
        storage.exists("groundtruth", "x")


def test_s3_is_a_documented_stub() -> None:
    with pytest.raises(NotImplementedError, match="S3"):
        make_storage("s3://bucket/prefix")
