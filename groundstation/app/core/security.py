"""Bearer tokens and roles.

A token reads ``hapgs_<id>_<secret>``: ``id`` finds the row, the SHA-256 of the high-entropy
``secret`` is compared with :func:`hmac.compare_digest`. Only the hash is stored.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from enum import IntEnum

__all__ = ["Role", "new_token_secret", "hash_secret", "split_token", "secrets_equal", "format_token"]


class Role(IntEnum):
    """Operator roles, ordered: each may do what the lower ones may."""

    viewer = 0
    engineer = 1
    approver = 2
    director = 3

    @classmethod
    def parse(cls, text: str) -> "Role":
        """Return the role named ``text``; ``ValueError`` naming the choices otherwise."""
        try:
            return cls[text]
        except KeyError:
            raise ValueError(f"role must be one of {', '.join(r.name for r in cls)}, got {text!r}") from None


def new_token_secret() -> str:
    """Return 256 bits of URL-safe randomness."""
    return secrets.token_urlsafe(32)


def hash_secret(secret: str) -> str:
    """SHA-256 hex digest of ``secret``."""
    return hashlib.sha256(secret.encode("utf-8")).hexdigest()


def format_token(token_id: int, secret: str) -> str:
    """The token string handed to the operator."""
    return f"hapgs_{token_id}_{secret}"


def split_token(token: str) -> tuple[int, str] | None:
    """Return ``(id, secret)`` of a well-formed token, else ``None``."""
    parts = token.strip().split("_", 2)
    if len(parts) != 3 or parts[0] != "hapgs" or not parts[1].isdigit() or not parts[2]:
        return None
    return int(parts[1]), parts[2]


def secrets_equal(secret: str, stored_hash: str) -> bool:
    """Constant-time comparison of ``secret``'s hash with ``stored_hash``."""
    return hmac.compare_digest(hash_secret(secret).encode(), stored_hash.encode())
