"""Output directories: only what hwdisplay wrote is replaced, one writer at a time, no interrupt leaves a mix.

Ownership
    Every directory written through :func:`atomic_directory` carries a manifest, :data:`MANIFEST`, listing
    every file and folder written into it (later additions such as ``play``'s ``timing.json`` are added by
    :func:`record_written`, and write over no file of their name that the manifest does not list,
    :func:`check_overwritable`). An existing ``--out`` is replaced only if it is empty or holds nothing but its
    manifest and what the manifest lists; anything else is refused before any work: a folder with files
    hwdisplay did not write, and one with a ``result.json`` but no manifest (another program's, or a result
    of an hwdisplay from before manifests), and one with a folder that cannot be written (its earlier result
    could not be removed once the new one is in place). Removing the earlier result removes only what its
    manifest lists.
One writer
    :func:`claim_output` holds an exclusive ``flock`` on ``.NAME.lock`` beside ``NAME`` (the holder's pid
    inside) from the check before any work to the end of the run; a second run into the same ``--out``
    refuses at once, naming the pid. The lock file is removed when the claim ends (one a killed run left is
    unlocked, and the next run takes it over).
Replacement
    The result is written into a hidden sibling ``.NAME.partial-*`` (marked as hwdisplay's by an incomplete
    manifest from its creation), then completed in the steps of :data:`STEPS`: ``written`` (the writer is
    done), the manifest completed, ``manifest``; then with SIGINT and SIGTERM held back
    (:func:`deferred_interrupts`): ownership of ``NAME`` checked again under the lock, ``commit``, the partial and
    ``NAME`` swapped in one system call (Linux ``renameat2(RENAME_EXCHANGE)``; where the file system lacks
    it, ``NAME`` is renamed aside and the partial onto it, the first rename undone if the second fails),
    ``swapped``, the earlier result removed entry by entry (``removing`` after the first), ``removed``; and
    only then is an interrupt taken. An interrupt or error at any step leaves at ``NAME`` either the earlier
    result (up to ``commit``) or the complete new one (from ``swapped``), and no hidden sibling; the
    interrupt leaves the claim as :class:`Interrupted`, whose ``outcome`` says which. The
    ``.NAME.partial-*`` siblings a killed run left (only those with a manifest) are removed by the next claim.
    A run killed outright (``kill -9``) also leaves the earlier or the new result at ``NAME``, except in the
    fallback between its two renames, where ``NAME`` is missing until the next claim puts the newer of the
    two complete ``.NAME.partial-*`` back (that file system has no atomic exchange).
"""

from __future__ import annotations

import ctypes
import errno
import fcntl
import functools
import glob
import json
import os
import secrets
import shutil
import signal
import threading
import warnings
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path, PurePosixPath
from typing import Any, TypeVar

from hwdisplay import __version__
from hwdisplay.errors import InputError

#: The hidden file that lists what hwdisplay wrote into a directory (relative POSIX paths).
MANIFEST = ".hwdisplay-manifest.json"
#: The manifest's format tag.
FORMAT = "hwdisplay-output/1"
#: Records of hwdisplay results: a directory holding one but no manifest is an older (or foreign) result.
RECORDS = ("result.json", "demo.json")
#: The replacement's steps, in order (``aside`` only where ``renameat2`` is missing); see the module docstring.
STEPS = ("written", "manifest", "commit", "aside", "swapped", "removing", "removed")

#: Called with each step's name as the replacement reaches it; tests raise ``KeyboardInterrupt`` from it.
step_hook: Callable[[str], None] | None = None

_AT_FDCWD, _RENAME_NOREPLACE, _RENAME_EXCHANGE = -100, 1, 2
_renameat2 = getattr(ctypes.CDLL(None, use_errno=True), "renameat2", None)
_claims: dict[Path, Claim] = {}
_Command = TypeVar("_Command", bound=Callable[..., Any])


class Interrupted(KeyboardInterrupt):
    """A ``KeyboardInterrupt`` that left a claimed run; ``outcome`` says what lies at the output now."""

    def __init__(self, outcome: str):
        super().__init__(outcome)
        self.outcome = outcome


class Claim:
    """One run's hold on an output directory: where it is, and whether the new result is in place yet."""

    def __init__(self, out: Path, location: Path):
        self.out = out  #: as given (for messages)
        self.location = location  #: absolute, its parent resolved
        self.earlier = False  #: an earlier result lies there
        self.committed = False  #: the new result lies there

    def outcome(self) -> str:
        """What an interrupt leaves at the output, in words."""
        if self.committed:
            return f"the new result is complete at {self.out}"
        if self.earlier:
            return f"the earlier result at {self.out} is unchanged"
        return f"nothing was written to {self.out}"


def _step(name: str) -> None:
    if step_hook is not None:
        step_hook(name)


@contextmanager
def deferred_interrupts() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back over the block; one that came is raised again after it.

    Python runs signal handlers in the main thread whichever thread the signal reached (a mask on one thread
    would not do: the BLAS and GL threads take them), so the handlers are swapped for one that notes the
    signal; elsewhere than in the main thread no ``KeyboardInterrupt`` can arise, and nothing is swapped.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    came: list[int] = []
    handlers = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM)}
    handlers = {signum: handler for signum, handler in handlers.items() if handler is not None}
    for signum in handlers:
        signal.signal(signum, lambda signum, frame: came.append(signum))
    try:
        yield
    finally:
        for signum, handler in handlers.items():
            signal.signal(signum, handler)
        if came:
            signal.raise_signal(came[0])  # to its own handler: KeyboardInterrupt, or what the process does


def _raise(error: OSError) -> None:
    raise error


def _entries(directory: Path) -> tuple[list[str], list[str]]:
    """The files and folders below ``directory``, as sorted relative POSIX paths (links count as files)."""
    files, folders = [], []
    for root, dirs, names in os.walk(directory, onerror=_raise):
        base = PurePosixPath(Path(root).relative_to(directory))
        for name in dirs:
            (files if os.path.islink(os.path.join(root, name)) else folders).append(str(base / name))
        files.extend(str(base / name) for name in names)
    return sorted(files), sorted(folders)


def _read_manifest(directory: Path) -> dict[str, Any] | None:
    """``directory``'s manifest, or ``None`` where it has none (or one that is not a valid manifest)."""
    try:
        manifest = json.loads((directory / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        return None
    for key in ("files", "folders"):
        entries = manifest.get(key)
        if not isinstance(entries, list) or not all(isinstance(e, str) for e in entries):
            return None
        if any(PurePosixPath(e).is_absolute() or ".." in PurePosixPath(e).parts or e in ("", ".") for e in entries):
            return None  # nothing outside the directory is ever listed
    return manifest


def _store_manifest(directory: Path, complete: bool, files: Iterable[str] = (), folders: Iterable[str] = ()) -> None:
    """Write ``directory``'s manifest (through a temporary file, so it is never seen half-written)."""
    manifest = {"format": FORMAT, "tool": f"hwdisplay {__version__}", "complete": complete,
                "files": sorted(set(files) - {MANIFEST}), "folders": sorted(folders)}
    temporary = directory / f"{MANIFEST}.tmp"
    temporary.write_text(json.dumps(manifest, indent=1) + "\n")
    os.replace(temporary, directory / MANIFEST)


def _names(entries: list[str]) -> str:
    shown = ", ".join(entries[:3])
    return shown if len(entries) <= 3 else f"{shown} and {len(entries) - 3} more"


def check_replaceable(out: str | Path) -> bool:
    """Raise ``InputError`` unless ``out`` is absent, empty or a directory hwdisplay wrote (see the module
    docstring); return whether it holds an earlier result."""
    out = Path(out)
    if out.is_symlink():
        raise InputError(f"out {out}: is a symbolic link; name the directory itself", field="out")
    if not out.exists():
        return False
    if not out.is_dir():
        raise InputError(f"out {out}: exists and is not a directory", field="out")
    try:
        files, folders = _entries(out)
    except OSError as error:
        raise InputError(f"out {out}: cannot be read ({error.strerror or error}), so it is not replaced",
                         field="out") from None
    if not files and not folders:
        return False
    manifest = _read_manifest(out)
    if manifest is None:
        older = ": another program's result, or one an hwdisplay without manifests wrote" \
            if any(name in RECORDS for name in files) else ""
        raise InputError(f"out {out}: holds {_names(sorted(files + folders))}, which hwdisplay did not write (no "
                         f"{MANIFEST}{older}), so it is not replaced; name a new or empty directory", field="out")
    foreign = sorted(set(files) - set(manifest["files"]) - {MANIFEST}) + sorted(set(folders) - set(manifest["folders"]))
    if foreign:
        raise InputError(f"out {out}: holds {_names(foreign)}, which hwdisplay did not write there, so it is "
                         "not replaced; move them or name a new directory", field="out")
    locked = [name for name in [".", *folders] if not os.access(out / name, os.W_OK | os.X_OK)]
    if locked:  # the earlier result could not be removed once the new one is in place
        where = _names([str(out) if name == "." else name for name in locked])
        raise InputError(f"out {out}: the earlier result in it cannot be removed ({where}: not writable), so it "
                         "is not replaced", field="out")
    return bool(set(files) - {MANIFEST})


def _remove_owned(directory: Path) -> None:
    """Remove what ``directory``'s manifest lists, the manifest and the folder; keep (and warn of) the rest."""
    manifest = _read_manifest(directory) or {"files": [], "folders": []}
    for n, name in enumerate(manifest["files"]):
        try:
            (directory / name).unlink()
        except FileNotFoundError:
            pass
        except OSError:
            continue  # no longer the file that was written (a folder now): kept
        if n == 0:
            _step("removing")
    for name in sorted(manifest["folders"], key=lambda f: -len(PurePosixPath(f).parts)):
        try:
            (directory / name).rmdir()
        except OSError:
            pass  # gone already, or holds something that was not written here: kept
    for name in (MANIFEST, f"{MANIFEST}.tmp"):
        try:
            (directory / name).unlink(missing_ok=True)
        except OSError:
            pass  # made unwritable meanwhile: the folder is kept (warned of below)
    try:
        directory.rmdir()
    except FileNotFoundError:
        pass
    except OSError:
        warnings.warn(f"{directory}: kept, it holds files hwdisplay did not write there", stacklevel=2)


def _rename2(source: Path, target: Path, flags: int) -> bool:
    """``renameat2(2)``; ``False`` where the C library or the file system lacks it (or the flag)."""
    if _renameat2 is None:
        return False
    if _renameat2(_AT_FDCWD, os.fsencode(source), _AT_FDCWD, os.fsencode(target), flags) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(code, os.strerror(code), str(target))


def _hidden_folder(location: Path) -> Path:
    """A new empty folder ``.NAME.partial-*`` beside ``location``, made as ``mkdir`` makes one: its mode follows
    the umask (``tempfile.mkdtemp``'s is 0700, which the result directory it becomes would keep)."""
    while True:
        folder = location.parent / f".{location.name}.partial-{secrets.token_hex(4)}"
        try:
            folder.mkdir()
            return folder
        except FileExistsError:
            continue


def _commit(work: Path, location: Path) -> Path | None:
    """Put the directory ``work`` at ``location``; return where what was there lies now (``None``: nothing)."""
    if not os.path.lexists(location):
        if not _rename2(work, location, _RENAME_NOREPLACE):
            os.rename(work, location)
        return None
    if _rename2(work, location, _RENAME_EXCHANGE):
        return work
    aside = _hidden_folder(location)
    os.rename(location, aside)  # onto the empty folder just made
    try:
        _step("aside")
        os.rename(work, location)
    except BaseException:
        os.rename(aside, location)
        raise
    return aside


def _remove_leftovers(location: Path) -> None:
    """Remove the hidden siblings of ``location`` that a killed run left (only those with a manifest); where
    ``location`` itself is missing (a run killed between the fallback's two renames), the newest complete
    one is put back there instead."""
    complete = []
    for path in location.parent.glob(f".{glob.escape(location.name)}.partial-*"):
        manifest = None if path.is_symlink() or not path.is_dir() else _read_manifest(path)
        if manifest is not None and manifest["complete"]:
            complete.append(path)
        elif manifest is not None:  # a result being written when its run was killed: all of it that run's
            shutil.rmtree(path, ignore_errors=True)
    complete.sort(key=lambda path: (path / MANIFEST).stat().st_mtime_ns)
    if complete and not os.path.lexists(location):
        os.rename(complete.pop(), location)
    for path in complete:
        _remove_owned(path)


def _lock(out: Path, location: Path) -> int:
    """Take the lock file beside ``location`` (see the module docstring); its descriptor."""
    path = location.parent / f".{location.name}.lock"
    while True:
        try:
            descriptor = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as error:
            raise InputError(f"out {out}: cannot write in {location.parent} ({error.strerror or error})",
                             field="out") from None
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(descriptor, 32).decode(errors="replace").strip()
            os.close(descriptor)
            raise InputError(f"out {out}: is being written by another hwdisplay run"
                             + (f" (pid {holder})" if holder.isdigit() else ""), field="out") from None
        try:
            if os.stat(path).st_ino == os.fstat(descriptor).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(descriptor)  # its holder removed it while we waited for it: take the new one
    os.ftruncate(descriptor, 0)
    os.write(descriptor, f"{os.getpid()}\n".encode())
    return descriptor


def _location(out: Path) -> Path:
    """Check where ``out`` lies before any work: its absolute path (parent resolved)."""
    resolved, cwd = out.resolve(), Path.cwd().resolve()
    if resolved == cwd or resolved in cwd.parents:
        raise InputError(f"out {out}: is the working directory or one of its parents; name a new directory",
                         field="out")
    parent = next(p for p in resolved.parents if p.exists())
    if not parent.is_dir():
        raise InputError(f"out {out}: {parent} is not a directory", field="out")
    return resolved


def _make_parents(out: Path, location: Path) -> list[Path]:
    """Make the missing folders above ``location``; those made, outermost first."""
    missing = [p for p in reversed(location.parents) if not p.exists()]
    try:
        for folder in missing:
            folder.mkdir()
    except OSError as error:
        _remove_folders(missing)
        raise InputError(f"out {out}: cannot make {folder} ({error.strerror or error})", field="out") from None
    return missing


def _remove_folders(folders: list[Path]) -> None:
    for folder in reversed(folders):
        try:
            folder.rmdir()
        except OSError:
            return  # not made by us after all, or no longer empty


@contextmanager
def claim_output(out: str | Path) -> Iterator[Claim]:
    """Hold ``out`` for a run: check it may become a result directory and lock it (see the module docstring).

    Raises ``InputError`` (naming ``--out``) for a file, a link, the working directory or its parents, a
    place that cannot be written, a directory hwdisplay did not write (or with files it did not write),
    and one another run holds. Missing parent folders are made (and removed again if no result came).
    Reentrant: a nested claim of the same directory in this process is the same claim. A
    ``KeyboardInterrupt`` leaves it as :class:`Interrupted`.
    """
    out = Path(out)
    location = _location(out)
    if location in _claims:
        yield _claims[location]
        return
    made = _make_parents(out, location)
    try:
        descriptor = _lock(out, location)
    except InputError:
        _remove_folders(made)
        raise
    claim = _claims[location] = Claim(out, location)
    try:
        _remove_leftovers(location)
        claim.earlier = check_replaceable(out)
        yield claim
    except KeyboardInterrupt:
        raise Interrupted(claim.outcome()) from None
    finally:
        with deferred_interrupts():
            del _claims[location]
            (location.parent / f".{location.name}.lock").unlink(missing_ok=True)
            os.close(descriptor)
            if not claim.committed:
                _remove_folders(made)


def holding_out(command: _Command) -> _Command:
    """Run the command ``command(args)`` holding ``args.out`` (:func:`claim_output`) from its first line."""
    @functools.wraps(command)
    def run(args, *rest, **options):
        with claim_output(args.out):
            return command(args, *rest, **options)
    return run  # type: ignore[return-value]


@contextmanager
def atomic_directory(out: str | Path) -> Iterator[Path]:
    """Yield a hidden folder that replaces ``out`` when the block completes without error, in the steps of the
    module docstring; ``out`` is held (:func:`claim_output`) throughout."""
    out = Path(out)
    with claim_output(out) as claim:
        work = _hidden_folder(claim.location)
        earlier = None
        try:
            _store_manifest(work, complete=False)
            yield work
            _step("written")
            _store_manifest(work, True, *_entries(work))
            _step("manifest")
            with deferred_interrupts():
                check_replaceable(out)  # again, under the lock: something may have been put there meanwhile
                _step("commit")
                earlier = _commit(work, claim.location)
                claim.committed = True
                _step("swapped")
                if earlier is not None:
                    _remove_owned(earlier)
                _step("removed")
        finally:
            with deferred_interrupts():
                if not claim.committed:
                    shutil.rmtree(work, ignore_errors=True)
                elif earlier is not None and os.path.lexists(earlier):
                    _remove_owned(earlier)


def check_overwritable(option: str, *paths: str | Path) -> None:
    """Raise ``InputError`` (naming ``option``) unless each of ``paths`` is new or a file that the manifest of a
    result directory above it lists: what a command adds to a finished result (``play --observe``'s report)
    replaces only what hwdisplay wrote there, never a file someone else put in it under that name."""
    for path in map(Path, paths):
        if not os.path.lexists(path):
            continue
        listed = path.is_file() and not path.is_symlink() and any(
            str(PurePosixPath(path.resolve().relative_to(folder))) in manifest["files"]
            for folder in path.resolve().parents if (manifest := _read_manifest(folder)) is not None)
        if not listed:
            raise InputError(f"{option}: {path} exists and hwdisplay did not write it there (not in the result's "
                             f"{MANIFEST}); not overwritten")


def record_written(*paths: str | Path) -> None:
    """Add files written into finished result directories (``play``'s timing record) to the manifest of each
    directory above them that has one, so that a later run may still replace the result."""
    for path in map(Path, paths):
        path = path.resolve()
        for folder in path.parents:
            manifest = _read_manifest(folder)
            if manifest is not None:
                files = [*manifest["files"], str(PurePosixPath(path.relative_to(folder)))]
                folders = [*manifest["folders"], *(str(PurePosixPath(p.relative_to(folder)))
                                                   for p in path.parents if folder in p.parents)]
                _store_manifest(folder, manifest["complete"], files, sorted(set(folders)))
