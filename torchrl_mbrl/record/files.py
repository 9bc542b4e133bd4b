"""A run directory's files that must survive crashes and faults: the run's lock and its verified checkpoints.

- :class:`RunDirLock`: one live run per directory. The lock is an ``flock`` on ``run_dir/run.lock`` (apart from the
  harness's ``.lock``, which it holds for the whole job): the kernel releases it when the holder dies, so a lock
  left by a killed process is simply taken over.
- :func:`save_checkpoint` / :func:`load_run_checkpoint`: ``checkpoint.pt`` written atomically (write, fsync, rename),
  the one before it kept as ``checkpoint.prev.pt``, and both listed with their SHA-256 in ``checkpoint.json``; a
  file whose digest is not listed (a bit flip, a truncation, a foreign file) is refused, not loaded.
- :class:`SignalGuard`: SIGTERM and Ctrl-C stop a run with an exception it records, and wait while a checkpoint is
  being written, so that they never leave its files half-written.
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import signal
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import torch

from torchrl_mbrl.compat import former_names

__all__ = ["DamagedCheckpointError", "RunDirBusyError", "RunDirLock", "RunInterrupted", "RunSetupError", "SignalGuard",
           "load_run_checkpoint", "save_checkpoint"]


log = logging.getLogger(__name__)

CHECKPOINT, PREVIOUS, MANIFEST = "checkpoint.pt", "checkpoint.prev.pt", "checkpoint.json"


class RunSetupError(RuntimeError):
    """A run that cannot start or resume as asked (its folder busy, its checkpoint damaged, its settings changed):
    the message says why and what the user can do; the recipes print it as one line and exit with status 2."""


class RunDirBusyError(RunSetupError):
    """Another live process runs in this run directory."""


class DamagedCheckpointError(RunSetupError):
    """A checkpoint that fails its checksum or cannot be read."""


# Locks this process holds, by folder: a second Run on the same folder in one process (a test, a notebook
# re-running a cell) takes the lock over instead of deadlocking against itself.
_HELD: dict[str, RunDirLock] = {}


class RunInterrupted(SystemExit):
    """SIGTERM inside a run: the run is recorded ``"interrupted"`` and the process exits with 128 + the signal."""

    def __init__(self, signum: int):
        super().__init__(128 + signum)
        self.signum = signum


class SignalGuard:
    """While installed (from the main thread, where signal handlers live), SIGTERM raises :class:`RunInterrupted`
    and Ctrl-C ``KeyboardInterrupt`` (where Ctrl-C is not ignored); one that comes inside :meth:`writing` waits
    for :meth:`raise_deferred`, once the files are consistent."""

    def __init__(self):
        self._previous: dict[int, Any] = {}  # the handlers it replaced, while installed
        self._deferred: int | None = None
        self._writing = False

    def install(self) -> None:
        if threading.current_thread() is threading.main_thread():
            self._previous[signal.SIGTERM] = signal.signal(signal.SIGTERM, self.handle)
            if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
                self._previous[signal.SIGINT] = signal.signal(signal.SIGINT, self.handle)

    def uninstall(self) -> None:
        for signum, previous in self._previous.items():  # None: a handler set outside Python
            signal.signal(signum, signal.SIG_DFL if previous is None else previous)
        self._previous = {}

    def handle(self, signum: int, frame) -> None:
        if self._writing:
            self._deferred = signum
            return
        _raise_for(signum)

    @contextmanager
    def writing(self) -> Iterator[None]:
        """A signal inside the block is deferred."""
        self._writing = True
        try:
            yield
        finally:
            self._writing = False

    def raise_deferred(self) -> None:
        if self._deferred is not None:
            _raise_for(self._deferred)


def _raise_for(signum: int) -> None:
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise RunInterrupted(signum)


class RunDirLock:
    """An exclusive lock on a run directory, naming its holder's pid in ``run.lock``.

    Examples:
        >>> import tempfile
        >>> lock = RunDirLock(tempfile.mkdtemp())
        >>> lock.acquire(); lock.holder() == os.getpid()
        True
        >>> lock.release(); lock.holder() is None
        True
    """

    def __init__(self, directory: str | os.PathLike):
        self.path = Path(directory) / "run.lock"
        self._fd: int | None = None

    def holder(self) -> int | None:
        """The pid written by the process that last took the lock (None if the file is empty or absent)."""
        try:
            text = self.path.read_text().strip()
        except FileNotFoundError:
            return None
        return int(text) if text.isdigit() else None

    def acquire(self) -> None:
        """Take the lock, or raise :class:`RunDirBusyError` naming the live holder's pid."""
        key = str(self.path.resolve())
        if key in _HELD:  # this process holds it already, through an abandoned Run: take it over
            _HELD.pop(key)._close()
        previous = self.holder()
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise RunDirBusyError(
                f"{self.path.parent} is in use by another run (pid {self.holder() or 'unknown'}): wait for it to end, "
                "or give this run another run_dir") from None
        if previous is not None and previous != os.getpid():
            log.warning("%s: taking over the lock left by pid %d, which no longer runs", self.path.parent, previous)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        _HELD[key] = self

    def release(self) -> None:
        """Give the lock up (nothing if it was taken over by another Run of this process since)."""
        if self._fd is None:
            return
        key = str(self.path.resolve())
        if _HELD.get(key) is self:
            del _HELD[key]
            os.ftruncate(self._fd, 0)
        self._close()

    def _close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _manifest(directory: Path) -> dict[str, dict] | None:
    """``checkpoint.json``'s entries; None if the file is absent, ``{}`` if it cannot be read."""
    try:
        data = json.loads((directory / MANIFEST).read_text())
    except FileNotFoundError:
        return None
    except (json.JSONDecodeError, UnicodeDecodeError):
        return {}
    return {k: v for k, v in data.items() if isinstance(v, dict)} if isinstance(data, dict) else {}


def _entry(path: Path, env_steps: int | None) -> dict:
    stat = path.stat()
    return {"sha256": _sha256(path), "env_steps": env_steps, "size": stat.st_size, "mtime_ns": stat.st_mtime_ns}


def _still_listed(path: Path, entry: dict | None) -> bool:
    """Whether ``path`` is still the file ``entry`` records: its size and time, then (if those moved) its digest."""
    if entry is None or not path.exists():
        return False
    stat = path.stat()
    if (entry.get("size"), entry.get("mtime_ns")) == (stat.st_size, stat.st_mtime_ns):
        return True  # untouched since it was written and hashed: no second read of a large file
    return _sha256(path) == entry.get("sha256")


def save_checkpoint(payload: Any, directory: str | os.PathLike, *, env_steps: int) -> Path:
    """Write ``payload`` (``torch.save``) as ``directory/checkpoint.pt``, keeping the one before it as
    ``checkpoint.prev.pt``; ``checkpoint.json`` lists both with their digest and env step. The manifest is
    written before the files rotate (the new file as ``"writing"``), so every checkpoint on disk is always listed,
    and a rotation cut short is finished by the next :func:`load_run_checkpoint`."""
    directory = Path(directory)
    newest, previous = directory / CHECKPOINT, directory / PREVIOUS
    tmp = directory / (CHECKPOINT + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(payload, f)
        f.flush()
        os.fsync(f.fileno())
    entry = _entry(tmp, int(env_steps))
    listed = {name: e for name, e in (_manifest(directory) or {}).items() if name in (CHECKPOINT, PREVIOUS)}
    # the file about to become the previous one keeps its record only if it still is that file (it may have been
    # swapped by hand, or be damaged: then it is not vouched for)
    kept = listed.get(CHECKPOINT) if _still_listed(newest, listed.get(CHECKPOINT)) else None
    _write_atomic(directory / MANIFEST, json.dumps({**listed, "writing": entry}, indent=1))
    if newest.exists():
        os.replace(newest, previous)
    os.replace(tmp, newest)  # a rename keeps the size and time the entry recorded
    rotated = {CHECKPOINT: entry, **({PREVIOUS: kept} if kept is not None else {})}
    _write_atomic(directory / MANIFEST, json.dumps(rotated, indent=1))
    _fsync_dir(directory)
    return newest


def load_run_checkpoint(directory: str | os.PathLike) -> Any | None:
    """The payload of ``directory/checkpoint.pt`` after checking its digest against ``checkpoint.json``; None
    when the run has no checkpoint. A checkpoint written before checksums existed (no manifest at all) loads
    unverified, with a warning; the next save lists it.

    Raises:
        DamagedCheckpointError: the file fails its checksum or cannot be unpickled, or the manifest is damaged; the
            message names the file and the choices (a new run_dir, or the previous checkpoint).
    """
    directory = Path(directory)
    newest, previous, tmp = directory / CHECKPOINT, directory / PREVIOUS, directory / (CHECKPOINT + ".tmp")
    manifest = _manifest(directory)
    if manifest is None:
        if not newest.exists():
            return None
        log.warning("%s has no %s (written before checkpoints were checksummed): loading it unverified", newest,
                    MANIFEST)
        return _load(newest, directory, {})
    if not newest.exists():
        if tmp.exists() and _sha256(tmp) == manifest.get("writing", {}).get("sha256"):
            os.replace(tmp, newest)  # the process died inside the rotation: the new file is whole, finish it
            log.warning("%s: finished the checkpoint rotation a stopped process left half done", directory)
        elif previous.exists():
            raise DamagedCheckpointError(_damaged(directory, f"{CHECKPOINT} is missing beside {PREVIOUS}", manifest))
        else:
            return None
    if not manifest:
        raise DamagedCheckpointError(_damaged(
            directory, f"{MANIFEST}, the checksum record, is damaged (to load {newest} unverified, delete it)",
            manifest))
    digest = _sha256(newest)
    if digest not in {e.get("sha256") for e in manifest.values()}:
        raise DamagedCheckpointError(_damaged(directory, f"{newest} fails its checksum (sha256 {digest[:12]}... is "
                                                         f"not one {MANIFEST} lists)", manifest))
    return _load(newest, directory, manifest)


def _load(path: Path, directory: Path, manifest: dict) -> Any:
    try:
        return torch.load(path, weights_only=False)
    except Exception as exc:  # a listed (or unlisted, older) file that still will not load
        raise DamagedCheckpointError(_damaged(directory, f"{path} cannot be read ({type(exc).__name__}: {exc})",
                                              manifest)) from exc


def _damaged(directory: Path, reason: str, manifest: dict) -> str:
    """The one-line refusal: why, and the choices left (the previous checkpoint where it verifies)."""
    previous = directory / PREVIOUS
    choices = "start over in a new run_dir"
    if previous.exists():
        by_digest = {e.get("sha256"): e for e in manifest.values()}
        entry = by_digest.get(_sha256(previous))  # by content: the file at that name may be the newer one
        if entry is not None:
            choices += (f", or resume from the previous checkpoint (env step {entry.get('env_steps')}): "
                        f"mv '{previous}' '{directory / CHECKPOINT}' and run again with resume=true")
    return f"cannot resume: {reason}; results.json is kept as it was. Choices: {choices}"


# the former name, for one release: torchrl.render.checkpoint.load_checkpoint loads a file; this reads a run's
__getattr__ = former_names(__name__, load_checkpoint=(f"{__name__}.load_run_checkpoint", load_run_checkpoint))
