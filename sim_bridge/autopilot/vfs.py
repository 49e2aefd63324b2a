"""In-memory filesystem behind the SITL's MAVLink FTP server.

Paths are absolute, ``/``-separated and normalised (``//`` and trailing ``/`` removed, ``.``
and ``..`` resolved inside the root). Directories are kept explicitly so empty ones exist.

Protection is by resolved path, not by a flag that travels with the file: a path published by
the vehicle (``write_file(..., protected=True)``) and every directory above it refuse every
change that would touch them, whatever the operation (write, truncate, create, remove, mkdir,
rmdir, rename from or to, a directory move that would carry them away or put something in
their place). After every change the filesystem checks that each protected path still holds
exactly the bytes the vehicle published (:meth:`VirtualFilesystem.check_protected`); a change
that would break this is refused before anything is modified.

Error tree (all ``OSError`` subclasses with the matching ``errno``)::

    OSError
     ├── FileNotFoundError   missing file, directory or parent
     ├── FileExistsError     create over an existing directory
     ├── IsADirectoryError / NotADirectoryError
     ├── PermissionError     a protected (vehicle-published) path or a directory above one
     └── VfsFull             the byte quota is exhausted (errno ENOSPC)
"""

from __future__ import annotations

import errno
import posixpath
from dataclasses import dataclass

__all__ = ["VirtualFilesystem", "VfsFull", "normalise_path"]


class VfsFull(OSError):
    """The filesystem quota (``capacity_bytes``) would be exceeded."""

    def __init__(self, path: str) -> None:
        super().__init__(errno.ENOSPC, "virtual filesystem full", path)


def normalise_path(path: str) -> str:
    """Return ``path`` as an absolute, normalised path (``"hapgs//a/"`` → ``"/hapgs/a"``)."""
    cleaned = posixpath.normpath("/" + path.strip().strip("\0"))
    return "/" + cleaned.lstrip("/")


@dataclass
class _File:
    data: bytearray


class VirtualFilesystem:
    """A small POSIX-like tree of byte files held in memory.

    Parameters
    ----------
    capacity_bytes : int
        Largest total size of all files, bytes.
    """

    def __init__(self, *, capacity_bytes: int = 16 * 1024 * 1024) -> None:
        self.capacity_bytes = capacity_bytes
        self._files: dict[str, _File] = {}
        self._dirs: set[str] = {"/"}
        #: protected path -> the exact bytes published there
        self._protected: dict[str, bytes] = {}

    # -- queries --------------------------------------------------------------------------
    def is_file(self, path: str) -> bool:
        """True if ``path`` is a file."""
        return normalise_path(path) in self._files

    def is_dir(self, path: str) -> bool:
        """True if ``path`` is a directory."""
        return normalise_path(path) in self._dirs

    def is_protected(self, path: str) -> bool:
        """True if ``path`` is a protected file or a directory above one (no change may touch it)."""
        return self._touches_protected(normalise_path(path))

    def check_protected(self) -> None:
        """Raise ``AssertionError`` unless every protected path holds exactly what was published."""
        for key, content in self._protected.items():
            entry = self._files.get(key)
            assert entry is not None and bytes(entry.data) == content, f"protected {key} changed"
            parent = posixpath.dirname(key)
            while True:
                assert parent in self._dirs, f"directory {parent} above protected {key} missing"
                if parent == "/":
                    break
                parent = posixpath.dirname(parent)

    def used_bytes(self) -> int:
        """Total size of all files, bytes."""
        return sum(len(f.data) for f in self._files.values())

    def read(self, path: str) -> bytes:
        """The whole content of file ``path``."""
        return bytes(self._file(path).data)

    def size(self, path: str) -> int:
        """Size of file ``path``, bytes."""
        return len(self._file(path).data)

    def list_dir(self, path: str) -> list[tuple[str, str, int]]:
        """Entries of directory ``path`` as ``(name, "dir"|"file", size_bytes)``, sorted by name."""
        key = self._existing_dir(path)
        prefix = key.rstrip("/") + "/"
        entries = [(d[len(prefix):], "dir", 0) for d in self._dirs
                   if d != key and d.startswith(prefix) and "/" not in d[len(prefix):]]
        entries += [(f[len(prefix):], "file", len(v.data)) for f, v in self._files.items()
                    if f.startswith(prefix) and "/" not in f[len(prefix):]]
        return sorted(entries)

    # -- changes --------------------------------------------------------------------------
    def write_file(self, path: str, data: bytes, *, protected: bool = False) -> None:
        """Create or replace file ``path`` with ``data`` (the vehicle's own call, not FTP's).

        ``protected`` publishes it read-only: from then on no other call may change the path,
        remove it, or move, remove or replace any directory above it.
        """
        key = self._new_entry(path)
        existing = self._files.get(key)
        old = len(existing.data) if existing else 0
        self._check_quota(key, len(data) - old)
        self._files[key] = _File(bytearray(data))
        if protected:
            self._protected[key] = bytes(data)
        elif key in self._protected:
            del self._protected[key]

    def create(self, path: str) -> None:
        """Create ``path`` empty, truncating an existing unprotected file."""
        key = self._new_entry(path)
        self._writable(key)
        self._files[key] = _File(bytearray())

    def open_for_write(self, path: str) -> None:
        """Make sure writable file ``path`` exists (created empty if missing)."""
        key = self._new_entry(path)
        self._writable(key)
        if key not in self._files:
            self._files[key] = _File(bytearray())

    def write_at(self, path: str, offset: int, data: bytes) -> None:
        """Write ``data`` at byte ``offset`` (zero-filling a gap)."""
        key = normalise_path(path)
        entry = self._file(key)
        self._writable(key)
        grow = max(0, offset + len(data) - len(entry.data))
        self._check_quota(key, grow)
        if offset > len(entry.data):
            entry.data.extend(bytes(offset - len(entry.data)))
        entry.data[offset:offset + len(data)] = data

    def truncate(self, path: str, length: int) -> None:
        """Cut (or zero-extend) file ``path`` to ``length`` bytes."""
        key = normalise_path(path)
        entry = self._file(key)
        self._writable(key)
        self._check_quota(key, max(0, length - len(entry.data)))
        if length <= len(entry.data):
            del entry.data[length:]
        else:
            entry.data.extend(bytes(length - len(entry.data)))

    def remove(self, path: str) -> None:
        """Remove file ``path``."""
        key = normalise_path(path)
        if key in self._dirs:
            raise IsADirectoryError(errno.EISDIR, "is a directory", key)
        self._file(key)
        self._writable(key)
        del self._files[key]

    def mkdir(self, path: str) -> None:
        """Create directory ``path`` (its parent must exist)."""
        key = normalise_path(path)
        if key in self._dirs or key in self._files:
            raise FileExistsError(errno.EEXIST, "exists", key)
        self._writable(key)
        self._dirs.add(self._new_entry(key))

    def rmdir(self, path: str) -> None:
        """Remove empty directory ``path``."""
        key = self._existing_dir(path)
        if key == "/":
            raise PermissionError(errno.EPERM, "cannot remove the root", key)
        self._writable(key)
        if self.list_dir(key):
            raise OSError(errno.ENOTEMPTY, "directory not empty", key)
        self._dirs.remove(key)

    def rename(self, old_path: str, new_path: str) -> None:
        """Rename a file or an (empty-target) directory; a file target is replaced.

        Refused (``PermissionError``) when either side is a protected path or a directory above
        one: moving ``/hapgs`` away and recreating it would otherwise let anybody publish a
        forged ``/hapgs/channel_map.json``.
        """
        old, new = normalise_path(old_path), self._new_entry(new_path)
        if old == "/":
            raise PermissionError(errno.EPERM, "cannot rename the root", old)
        self._writable(old)
        self._writable(new)
        if old in self._files:
            if new in self._dirs:
                raise IsADirectoryError(errno.EISDIR, "target is a directory", new)
            files = dict(self._files)
            files[new] = files.pop(old)
            self._commit(self._dirs, files)
        elif old in self._dirs:
            if new in self._dirs or new in self._files or new.startswith(old + "/"):
                raise FileExistsError(errno.EEXIST, "target exists", new)
            prefix = old + "/"
            dirs = {new + d[len(old):] if d == old or d.startswith(prefix) else d for d in self._dirs}
            files = {(new + f[len(old):] if f.startswith(prefix) else f): v for f, v in self._files.items()}
            self._commit(dirs, files)
        else:
            raise FileNotFoundError(errno.ENOENT, "no such file or directory", old)

    # -- helpers --------------------------------------------------------------------------
    def _file(self, path: str) -> _File:
        key = normalise_path(path)
        try:
            return self._files[key]
        except KeyError:
            if key in self._dirs:
                raise IsADirectoryError(errno.EISDIR, "is a directory", key) from None
            raise FileNotFoundError(errno.ENOENT, "no such file", key) from None

    def _existing_dir(self, path: str) -> str:
        key = normalise_path(path)
        if key in self._files:
            raise NotADirectoryError(errno.ENOTDIR, "not a directory", key)
        if key not in self._dirs:
            raise FileNotFoundError(errno.ENOENT, "no such directory", key)
        return key

    def _new_entry(self, path: str) -> str:
        key = normalise_path(path)
        if key == "/":
            raise IsADirectoryError(errno.EISDIR, "is a directory", key)
        parent = posixpath.dirname(key)
        if parent not in self._dirs:
            raise FileNotFoundError(errno.ENOENT, "parent directory missing", parent)
        if key in self._dirs:
            raise IsADirectoryError(errno.EISDIR, "is a directory", key)
        return key

    def _touches_protected(self, key: str) -> bool:
        if key in self._protected:
            return True
        prefix = key.rstrip("/") + "/"
        return any(p.startswith(prefix) for p in self._protected)

    def _writable(self, key: str) -> None:
        if key in self._protected:
            raise PermissionError(errno.EACCES, "file is published by the vehicle (read-only)", key)
        if self._touches_protected(key):
            raise PermissionError(errno.EACCES, "directory holds files published by the vehicle", key)

    def _commit(self, dirs: set[str], files: dict[str, _File]) -> None:
        # a multi-path change is built aside and only taken if every protected path survives it
        for key, content in self._protected.items():
            entry = files.get(key)
            if entry is None or entry is not self._files.get(key) or bytes(entry.data) != content:
                raise PermissionError(errno.EACCES, "change would move or replace a protected file", key)
        self._dirs, self._files = dirs, files

    def _check_quota(self, key: str, growth: int) -> None:
        if growth > 0 and self.used_bytes() + growth > self.capacity_bytes:
            raise VfsFull(key)
