"""``--watch DIR``: the newest *complete* cloud file that the camera software writes into a folder.

"Newest" is by modification time. A file counts as complete when it has not changed (size and
modification time) for ``settle_s`` seconds. A file renamed into the folder after being written
elsewhere keeps the modification time of its last write, so it is taken as soon as that write is
``settle_s`` old (at once if it already is); a file still being written keeps moving its
modification time and is waited for (up to ``wait_s``), then skipped in favour of the newest
older complete one. Names that writers use for partial files are never read: hidden files
(``.name``) and ``*.tmp``, ``*.part``, ``*.partial``, ``*.crdownload``, ``*~``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Optional

from .errors import PinposeError

WATCH_EXTENSIONS = (".ply", ".pcd", ".npy", ".xyz", ".csv", ".txt")
_PARTIAL_SUFFIXES = (".tmp", ".part", ".partial", ".crdownload", "~", ".swp")


class Watcher:
    """Finds the newest complete cloud in ``folder``.

    Parameters
    ----------
    folder : path
    settle_s : float
        Quiet time after the last change before a file is read.
    wait_s : float
        How long :meth:`newest_complete` waits for the newest file to settle.
    max_age_s : float, optional
        Refuse clouds older than this (a stale cloud paired with a new robot pose is wrong).
    extensions : tuple of str
    """

    def __init__(self, folder, settle_s: float = 0.5, wait_s: float = 5.0, max_age_s: Optional[float] = None,
                 extensions: tuple[str, ...] = WATCH_EXTENSIONS):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise PinposeError("FILE_NOT_FOUND", f"--watch: {self.folder} is not a folder")
        self.settle_s = float(settle_s)
        self.wait_s = float(wait_s)
        self.max_age_s = max_age_s
        self.extensions = tuple(e.lower() for e in extensions)

    def candidates(self) -> list[tuple[float, int, Path]]:
        """``(mtime, size, path)`` of readable cloud files, newest first."""
        out = []
        try:
            entries = list(os.scandir(self.folder))
        except OSError as exc:
            raise PinposeError("FILE_NOT_FOUND", f"--watch: cannot list {self.folder} ({exc})") from None
        for e in entries:
            name = e.name
            if name.startswith(".") or name.lower().endswith(_PARTIAL_SUFFIXES):
                continue
            if not name.lower().endswith(self.extensions):
                continue
            try:
                st = e.stat()
            except OSError:  # vanished meanwhile
                continue
            if not e.is_file() or st.st_size == 0:
                continue
            out.append((st.st_mtime, st.st_size, Path(e.path)))
        out.sort(key=lambda t: (t[0], t[2].name), reverse=True)
        return out

    def _settled(self, path: Path, mtime: float, size: int, deadline: float) -> bool:
        """Wait (until ``deadline``) for ``path`` to stay unchanged for ``settle_s``."""
        while True:
            now = time.time()
            if now - mtime >= self.settle_s:
                try:
                    st = path.stat()
                except OSError:
                    return False
                if st.st_size == size and st.st_mtime == mtime:
                    return True
                mtime, size = st.st_mtime, st.st_size
                continue
            if time.monotonic() >= deadline:
                return False
            time.sleep(min(0.05, max(0.0, self.settle_s - (now - mtime)) + 0.005))
            try:
                st = path.stat()
            except OSError:
                return False
            mtime, size = st.st_mtime, st.st_size

    def newest_complete(self) -> Path:
        """The newest complete cloud; ``FILE_NOT_FOUND`` when there is none (or only stale ones)."""
        deadline = time.monotonic() + self.wait_s
        for mtime, size, path in self.candidates():
            if self._settled(path, mtime, size, deadline):
                if self.max_age_s is not None and time.time() - path.stat().st_mtime > self.max_age_s:
                    raise PinposeError(
                        "FILE_NOT_FOUND",
                        f"--watch: the newest complete cloud {path.name} is older than {self.max_age_s:g} s",
                    )
                return path
        raise PinposeError("FILE_NOT_FOUND", f"--watch: no complete cloud file in {self.folder}")
