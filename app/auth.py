"""Passwords (argon2id, A1) and API tokens (32 random bytes, only the sha256 stored, A3)."""

from __future__ import annotations

import functools
import hashlib
import secrets

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError

_hasher = PasswordHasher()  # argon2id with the library's current parameters


def hash_password(password: str) -> str:
    return _hasher.hash(password)


@functools.lru_cache(maxsize=1)
def dummy_hash() -> str:
    """A hash of a random password with the current parameters: verifying against it costs
    what verifying a real account costs (no timing difference for unknown emails)."""
    return _hasher.hash(secrets.token_urlsafe(16))


def verify_password(stored: str, password: str) -> tuple[bool, str | None]:
    """``(ok, new_hash)``; ``new_hash`` is set when the parameters changed (rehash at login)."""
    try:
        _hasher.verify(stored, password)
    except (VerificationError, InvalidHashError):
        return False, None
    return True, (_hasher.hash(password) if _hasher.check_needs_rehash(stored) else None)


def new_token() -> tuple[str, str]:
    """A fresh bearer token and the sha256 that is stored."""
    # The prefix names the secret for scanners and keeps a leading "-" (url-safe base64)
    # from reading as an option in ``featbench submit --token TOKEN``.
    token = "fbt_" + secrets.token_urlsafe(32)
    return token, token_digest(token)


def token_digest(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()
