"""Safe extraction of a model archive: members with relative paths only, no '..', no links.

:func:`gym_drex.store.install` takes a model folder packed as a ``.zip`` or a tar file;
every member is checked before anything is written, and tar members are written by
hand, so that nothing in the archive can land outside the target folder.
"""

from __future__ import annotations

import shutil
from pathlib import Path

__all__ = ["ARCHIVE_SUFFIXES", "extract"]

#: The file endings :func:`extract` takes.
ARCHIVE_SUFFIXES = (".zip", ".tar.gz", ".tgz", ".tar")


def _check_member(name: str, archive: Path) -> None:
    pure = Path(name)
    if name.startswith(("/", "\\")) or pure.is_absolute() or (len(name) > 1 and name[1] == ":"):
        raise ValueError(
            f"Archive {str(archive)!r} should hold only relative paths. Member {name!r} is "
            f"absolute; refusing to extract it"
        )
    if ".." in pure.parts or ".." in Path(name.replace("\\", "/")).parts:
        raise ValueError(
            f"Archive {str(archive)!r} should hold no '..' in member paths. Member {name!r} "
            f"would land outside the target; refusing to extract it"
        )


def extract(archive: Path, dest: Path) -> None:
    """Extract ``archive`` (a .zip, .tar.gz, .tgz or .tar) into ``dest``, after checking
    every member: relative paths, no '..', no links.

    Example:
        >>> import tempfile, zipfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> with zipfile.ZipFile(d / "m.zip", "w") as zf:
        ...     zf.writestr("m/card.json", "{}")
        >>> extract(d / "m.zip", d / "out")
        >>> sorted(p.name for p in (d / "out" / "m").iterdir())
        ['card.json']
        >>> with zipfile.ZipFile(d / "bad.zip", "w") as zf:
        ...     zf.writestr("../evil", "x")
        >>> extract(d / "bad.zip", d / "out2")
        Traceback (most recent call last):
        ...
        ValueError: Archive ... should hold no '..' in member paths. Member '../evil' ...

    Raises:
        ValueError: for an unreadable archive or a member that is absolute, holds
            '..', or is a link or a special file.
    """
    import tarfile
    import zipfile

    name = archive.name.lower()
    try:
        if name.endswith(".zip"):
            _extract_zip(archive, dest)
        else:
            _extract_tar(archive, dest)
    except (zipfile.BadZipFile, tarfile.TarError, EOFError) as e:
        kind = "zip" if name.endswith(".zip") else "tar"
        raise ValueError(
            f"`source` {str(archive)!r} should be a readable {kind} archive: {e}"
        ) from None


def _extract_zip(archive: Path, dest: Path) -> None:
    import zipfile

    with zipfile.ZipFile(archive) as zf:
        for info in zf.infolist():
            _check_member(info.filename, archive)
            if (info.external_attr >> 16) & 0o170000 == 0o120000:
                raise ValueError(
                    f"Archive {str(archive)!r} should hold only files and folders. "
                    f"Member {info.filename!r} is a symbolic link"
                )
        zf.extractall(dest)


def _extract_tar(archive: Path, dest: Path) -> None:
    import tarfile

    with tarfile.open(archive) as tf:
        members = tf.getmembers()
        for m in members:
            _check_member(m.name, archive)
            if not (m.isfile() or m.isdir()):
                raise ValueError(
                    f"Archive {str(archive)!r} should hold only files and folders. Member "
                    f"{m.name!r} is a {'link' if m.issym() or m.islnk() else 'special file'}"
                )
        for m in members:  # checked above; extract by hand so nothing else is honoured
            target = dest / m.name
            if m.isdir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            src = tf.extractfile(m)
            assert src is not None
            with src, open(target, "wb") as out:
                shutil.copyfileobj(src, out)
