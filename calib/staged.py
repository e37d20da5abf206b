"""Files written all or nothing: every output of a command is first written beside its destination
(a hidden temporary file in the same folder, or a hidden temporary folder for a folder that does not
exist yet) and moved into place only when all of them were written, so a command that fails half-way
leaves nothing behind. A file moves with `os.replace` (atomic on one file system: a reader never sees
half a file)."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from types import TracebackType

from vservo.servo.errors import InputError


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _refuse(dest: Path, exc: OSError) -> InputError:
    why = exc.strerror or str(exc) if dest.parent.is_dir() else f"there is no folder {dest.parent}"
    return InputError(f"cannot write {dest}: {why}; nothing written")


class Staged:
    """Outputs staged for one command; a context manager that discards them on an exception."""

    def __init__(self) -> None:
        self._files: list[tuple[Path, Path]] = []  # (temporary file, destination)
        self._folders: dict[Path, Path] = {}  # destination folder -> its temporary folder

    def folder(self, dest: str | Path) -> None:
        """Files staged under `dest` go to a new folder there (or into the existing one)."""
        dest = Path(dest)
        if dest.is_dir() or dest in self._folders:
            return
        if dest.exists() or dest.is_symlink():
            raise InputError(f"cannot write {dest}: it exists and is not a folder; nothing written")
        try:
            tmp = Path(tempfile.mkdtemp(dir=dest.parent, prefix=f".{dest.name}."))
            tmp.chmod(0o777 & ~_umask())
        except OSError as exc:
            raise _refuse(dest, exc) from None
        self._folders[dest] = tmp

    def path(self, dest: str | Path) -> Path:
        """Where to write what becomes `dest` on commit."""
        dest = Path(dest)
        if dest.parent in self._folders:
            return self._folders[dest.parent] / dest.name
        if dest.is_dir():
            raise InputError(f"cannot write {dest}: it is a folder; nothing written")
        try:
            fd, name = tempfile.mkstemp(dir=dest.parent, prefix=f".{dest.name}.", suffix=".tmp")
            os.close(fd)
            os.chmod(name, 0o666 & ~_umask())
        except OSError as exc:
            raise _refuse(dest, exc) from None
        self._files.append((Path(name), dest))
        return Path(name)

    def write(self, dest: str | Path, data: str | bytes) -> None:
        tmp = self.path(dest)
        try:
            if isinstance(data, bytes):
                tmp.write_bytes(data)
            else:
                tmp.write_text(data, encoding="utf-8")
        except OSError as exc:
            raise _refuse(Path(dest), exc) from None

    def commit(self) -> None:
        """Moves every staged output into place."""
        try:
            for tmp, dest in self._files:
                os.replace(tmp, dest)
            for dest, tmp in self._folders.items():
                os.rename(tmp, dest)
        except OSError as exc:
            self.discard()
            raise InputError(f"cannot move an output into place: {exc}") from None
        self._files, self._folders = [], {}

    def discard(self) -> None:
        for tmp, _ in self._files:
            tmp.unlink(missing_ok=True)
        for tmp in self._folders.values():
            shutil.rmtree(tmp, ignore_errors=True)
        self._files, self._folders = [], {}

    def __enter__(self) -> Staged:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if kind is not None:
            self.discard()
