"""In-memory filesystem behind the SITL's MAVLink FTP server.

Paths are absolute, ``/``-separated and normalised (``//`` and trailing ``/`` removed, ``.``
and ``..`` resolved inside the root). Directories are kept explicitly so empty ones exist.

Error tree (all ``OSError`` subclasses with the matching ``errno``)::

    OSError
     ├── FileNotFoundError   missing file, directory or parent
     ├── FileExistsError     create over an existing directory
     ├── IsADirectoryError / NotADirectoryError
     ├── PermissionError     a protected (vehicle-published) file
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
    protected: bool = False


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

    # -- queries --------------------------------------------------------------------------
    def is_file(self, path: str) -> bool:
        """True if ``path`` is a file."""
        return normalise_path(path) in self._files

    def is_dir(self, path: str) -> bool:
        """True if ``path`` is a directory."""
        return normalise_path(path) in self._dirs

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
        """Create or replace file ``path`` with ``data`` (``protected`` files refuse FTP changes)."""
        key = self._new_entry(path)
        existing = self._files.get(key)
        old = len(existing.data) if existing else 0
        self._check_quota(key, len(data) - old)
        self._files[key] = _File(bytearray(data), protected)

    def create(self, path: str) -> None:
        """Create ``path`` empty, truncating an existing unprotected file."""
        key = self._new_entry(path)
        self._writable(key)
        self._files[key] = _File(bytearray())

    def open_for_write(self, path: str) -> None:
        """Make sure writable file ``path`` exists (created empty if missing)."""
        key = self._new_entry(path)
        if key not in self._files:
            self._files[key] = _File(bytearray())
        self._writable(key)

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
        self._dirs.add(self._new_entry(key))

    def rmdir(self, path: str) -> None:
        """Remove empty directory ``path``."""
        key = self._existing_dir(path)
        if key == "/":
            raise PermissionError(errno.EPERM, "cannot remove the root", key)
        if self.list_dir(key):
            raise OSError(errno.ENOTEMPTY, "directory not empty", key)
        self._dirs.remove(key)

    def rename(self, old_path: str, new_path: str) -> None:
        """Rename a file or an (empty-target) directory; a file target is replaced."""
        old, new = normalise_path(old_path), self._new_entry(new_path)
        if old in self._files:
            self._writable(old)
            if new in self._dirs:
                raise IsADirectoryError(errno.EISDIR, "target is a directory", new)
            if new in self._files:
                self._writable(new)
            self._files[new] = self._files.pop(old)
        elif old in self._dirs and old != "/":
            if new in self._dirs or new in self._files or new.startswith(old + "/"):
                raise FileExistsError(errno.EEXIST, "target exists", new)
            prefix = old + "/"
            self._dirs = {new + d[len(old):] if d == old or d.startswith(prefix) else d for d in self._dirs}
            self._files = {(new + f[len(old):] if f.startswith(prefix) else f): v for f, v in self._files.items()}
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

    def _writable(self, key: str) -> None:
        entry = self._files.get(key)
        if entry is not None and entry.protected:
            raise PermissionError(errno.EACCES, "file is published by the vehicle (read-only)", key)

    def _check_quota(self, key: str, growth: int) -> None:
        if growth > 0 and self.used_bytes() + growth > self.capacity_bytes:
            raise VfsFull(key)
