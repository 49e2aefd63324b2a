"""Creating, listing, revoking and checking bearer tokens."""

from __future__ import annotations

from ..core.errors import Unauthenticated
from ..core.security import Role, format_token, hash_secret, new_token_secret, secrets_equal, split_token
from ..db import Database, utc_now
from ..models import Operator, TokenRow

__all__ = ["TokenStore"]


class TokenStore:
    """Tokens in the database, stored as SHA-256 of their secret."""

    def __init__(self, db: Database) -> None:
        self._db = db

    def create(self, name: str, role: Role | str) -> str:
        """Create a token for ``name`` with ``role`` and return it (shown once, never stored)."""
        role = role if isinstance(role, Role) else Role.parse(role)
        name = name.strip()
        if not name or len(name) > 64:
            raise ValueError(f"name must be 1..64 characters, got {name!r}")
        secret = new_token_secret()
        cursor = self._db.execute(
            "INSERT INTO tokens (name, role, secret_sha256, created_at) VALUES (?,?,?,?)",
            (name, role.name, hash_secret(secret), utc_now()),
        )
        return format_token(int(cursor.lastrowid), secret)

    def list(self) -> list[TokenRow]:
        """All tokens (hashes only), oldest first."""
        return [TokenRow.from_row(r) for r in self._db.query("SELECT * FROM tokens ORDER BY id")]

    def revoke(self, token_id: int) -> None:
        """Revoke token ``token_id``; ``LookupError`` when unknown."""
        cursor = self._db.execute(
            "UPDATE tokens SET revoked_at = ? WHERE id = ? AND revoked_at IS NULL", (utc_now(), token_id)
        )
        if cursor.rowcount == 0:
            raise LookupError(f"no active token with id {token_id}")

    def authenticate(self, token: str | None) -> Operator:
        """Return the operator holding ``token``; :class:`Unauthenticated` otherwise."""
        if not token:
            raise Unauthenticated("a bearer token is required (Authorization: Bearer hapgs_...)")
        parts = split_token(token)
        row = None if parts is None else self._db.query_one("SELECT * FROM tokens WHERE id = ?", (parts[0],))
        # compare even when the row is missing so a wrong id costs as long as a wrong secret
        stored = row["secret_sha256"] if row is not None else "0" * 64
        secret = parts[1] if parts is not None else ""
        if not secrets_equal(secret, stored) or row is None or row["revoked_at"] is not None:
            raise Unauthenticated("unknown or revoked token")
        return Operator(row["name"], Role[row["role"]], token_id=int(row["id"]))
