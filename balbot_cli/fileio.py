"""Input and output policy: what balbot reads and what it may replace, in one place.

Inputs (the parameter file, a saved design) must be regular files of at most
:data:`MAX_INPUT_BYTES`; they are opened without blocking (a FIFO cannot hang the
command), read with a bound (``/dev/zero`` cannot exhaust memory), and TOML/JSON text
nested deeper than :data:`MAX_NESTING` is refused before a recursive parser sees it.

Outputs must be a regular file or not exist (a folder, for folder outputs); never a
device, FIFO, socket or a symbolic link to one, never the same file as one of the
command's inputs, and their parent folder must exist and be writable by this process
(``os.access`` with the effective ids: what the user may do, which is all for root).  A
name that ends in ``/`` names a folder: an output file or an input so spelled is refused
(pathlib drops the slash; :func:`given_path` keeps it, see :func:`spelled`).  A dangling
symbolic link is never written through or created, a path longer than the system's
``PATH_MAX`` is refused before any work, and an existing output folder is swapped only
where the user may write both the folder and its parent (the new folder keeps the old
one's mode and, for root, its owner).  A file is written to a temporary
file next to it and renamed over the target; a folder is built in full in a hidden
sibling folder and swapped in with one atomic exchange (two renames where the system has
no exchange), so a kill at any instant leaves the complete old or the complete new
output.  Hidden staging folders left by a killed run (``.NAME.balbot-*``) are removed by
the next write of the same folder.

Pure library: every refusal is an :class:`~balbot_cli.errors.InputError` subclass
carrying one line; nothing here prints.  Stdlib only (imported by ``balbot --help``).
"""

from __future__ import annotations

import ctypes
import errno
import os
import re
import shutil
import stat
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from .errors import InputError, OptionError

__all__ = [
    "MAX_INPUT_BYTES", "MAX_NESTING", "MAX_NAME_BYTES", "InputFile", "read_input",
    "check_nesting", "check_output_file", "check_output_dir", "write_file", "write_dir",
    "Inputs", "PATH_MAX", "given_path", "spelled", "check_spelling",
]

#: Largest accepted input file [bytes] (the lab robot's parameter file is ~5 kB).
MAX_INPUT_BYTES = 1 << 20
#: Deepest accepted nesting of TOML/JSON arrays and tables/objects.
MAX_NESTING = 32
#: Longest accepted path component [bytes] (Linux NAME_MAX).
MAX_NAME_BYTES = 255
#: Longest accepted path, absolute, with its terminating NUL [bytes] (Linux PATH_MAX).
PATH_MAX = 4096

#: The inputs of one command, ``{label: path}`` (``None`` entries are ignored), e.g.
#: ``{"PARAMS": params, "--design": design}``.
Inputs = Mapping[str, "str | os.PathLike[str] | None"]

_KIND = {stat.S_IFREG: "a file", stat.S_IFCHR: "a character device",
         stat.S_IFBLK: "a block device", stat.S_IFIFO: "a FIFO (named pipe)",
         stat.S_IFSOCK: "a socket", stat.S_IFDIR: "a directory", stat.S_IFLNK: "a symbolic link"}


def _kind(mode: int) -> str:
    return _KIND.get(stat.S_IFMT(mode), "not a regular file")


def _size(n: int) -> str:
    return f"{n / (1 << 20):g} MiB" if n >= 1 << 20 else f"{n} bytes"


class _GivenPath(type(Path())):  # type: ignore[misc]
    """A :class:`~pathlib.Path` that remembers the text it was made from (``given``)."""

    given: str | None = None


def given_path(text: str | os.PathLike[str]) -> Path:
    """``Path(text)`` that remembers ``text`` as typed: pathlib drops a trailing ``/``
    (``Path("new/") == Path("new")``), which names a folder (see :func:`spelled`)."""
    p = _GivenPath(text)
    p.given = os.fspath(text)
    return p


def spelled(path: str | os.PathLike[str]) -> str:
    """The path as the user typed it: a :func:`given_path`'s text, else ``os.fspath``."""
    given = getattr(path, "given", None)
    return given if isinstance(given, str) else os.fspath(path)


def _names_folder(path: str | os.PathLike[str]) -> bool:
    """Whether the path, as typed, can only name a folder (``new/``, ``x/.``, ``..``)."""
    text = spelled(path)
    return text.endswith(("/", os.sep)) or os.path.basename(text) in (".", "..")


def check_spelling(path: str | os.PathLike[str], *, option: str) -> None:
    """Refuse a path typed as a folder (ending in ``/``) that names an existing non-folder
    (``robot.toml/``): the kernel would say "Not a directory"; pathlib would silently drop
    the slash and use the file."""
    text = spelled(path)
    if not _names_folder(text):
        return
    base = text
    while base.endswith(("/", os.sep, "/.", os.sep + ".")) and base.strip("/." + os.sep):
        base = base.rstrip("/" + os.sep)
        base = base[:-1] if base.endswith(".") and base[:-1].endswith(("/", os.sep)) \
            else base
    try:
        st = os.stat(base)
    except (OSError, ValueError):
        return  # missing or unreadable: the command's own checks say why
    if not stat.S_ISDIR(st.st_mode):
        raise OptionError(option, f"{_show(text)} ends in '/', which names a folder, but"
                          f" {_show(base)} is {_kind(st.st_mode)} (drop the '/')")


def _show(text: str | os.PathLike[str]) -> str:
    """A path for a message: quoted, and shortened when very long (one readable line)."""
    s = os.fspath(text)
    if len(s) <= 160:
        return repr(s)
    return f"{s[:60] + '...' + s[-60:]!r} ({len(s)} characters)"


def short_path(text: str | os.PathLike[str]) -> str:
    """A path as a message names it (unquoted): itself up to 160 characters, else its first
    and last 60 with the length, so that an error about a 5,000-character path stays one
    readable line."""
    s = os.fspath(text)
    if len(s) <= 160:
        return s
    return f"{s[:60]}...{s[-60:]} ({len(s)} characters)"


def _check_names(path: str | os.PathLike[str], fail: Callable[[str], InputError]) -> None:
    text = spelled(path)
    try:
        sizes = [len(os.fsencode(part)) for part in Path(text).parts]
        total = len(os.fsencode(os.path.abspath(text))) if "\0" not in text else 0
    except (UnicodeError, ValueError):
        raise fail("invalid path") from None
    for size in sizes:
        if size > MAX_NAME_BYTES:
            raise fail(f"a path component is longer than {MAX_NAME_BYTES} bytes"
                       f" ({size} bytes)")
    if total >= PATH_MAX:
        raise fail(f"the path is too long ({total} bytes, absolute; the system's limit is"
                   f" {PATH_MAX - 1})")


_EFFECTIVE = os.access in os.supports_effective_ids


def _may_write(folder: str | os.PathLike[str]) -> bool:
    """Whether this process may create and rename entries in ``folder`` (its effective
    ids, like the kernel: a 555 folder is refused to a user, not to root; a read-only
    mount to everyone)."""
    try:
        return os.access(folder, os.W_OK | os.X_OK, effective_ids=_EFFECTIVE)
    except (OSError, ValueError):
        return False


def _dangling_link(text: str) -> str | None:
    """The first prefix of ``text`` that is a dangling or looping symbolic link."""
    parts = Path(text).parts
    for i in range(1, len(parts) + 1):
        prefix = os.path.join(*parts[:i])
        if not os.path.lexists(prefix):
            return None
        if os.path.islink(prefix) and not os.path.exists(prefix):
            return prefix
    return None


def _os_reason(exc: OSError) -> str:
    if exc.errno in (errno.ENOENT, errno.ENOTDIR):
        return "no such file"
    if exc.errno == errno.ENAMETOOLONG:
        return "path too long"
    if exc.errno in (errno.ELOOP,):
        return "too many levels of symbolic links"
    return f"cannot read ({exc.strerror or exc})"


# --------------------------------------------------------------------------- input
@dataclass(frozen=True)
class InputFile:
    """The bytes of an input file and its identity (for the same-file output check)."""

    path: Path
    data: bytes
    dev: int
    ino: int


def read_input(path: str | os.PathLike[str], *, fail: Callable[[str], InputError],
               expected: str = "a regular file", limit: int = MAX_INPUT_BYTES) -> InputFile:
    """Read a regular input file of at most ``limit`` bytes.

    Parameters
    ----------
    path : path-like
    fail : callable
        Builds the error from the reason, e.g. ``lambda why: OptionError("--design",
        f"{path}: {why}")``.
    expected : str
        What the file should be, for "is a folder, expected ..." messages.
    limit : int
        Largest accepted size [bytes].

    Raises
    ------
    InputError
        Whatever ``fail`` builds: missing, unreadable, not a regular file (device, FIFO,
        socket, folder), larger than ``limit``, or an overlong path component.
    """
    p = Path(path)
    _check_names(path, fail)
    try:
        st = os.stat(p)
    except (OSError, ValueError) as exc:  # ValueError: NUL byte in the path
        raise fail(_os_reason(exc) if isinstance(exc, OSError) else "invalid path") from None
    if _names_folder(path) and not stat.S_ISDIR(st.st_mode):
        raise fail(f"{_show(spelled(path))} ends in '/', which names a folder, but it is not"
                   f" one; expected {expected} (drop the '/')")
    if not stat.S_ISREG(st.st_mode):
        raise fail(f"is {_kind(st.st_mode)}, expected {expected}")
    if st.st_size > limit:
        raise fail(f"is larger than {_size(limit)} ({st.st_size} bytes); expected {expected}")
    try:  # O_NONBLOCK: a FIFO swapped in after the stat cannot block the open
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise fail(_os_reason(exc)) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise fail(f"is {_kind(st.st_mode)}, expected {expected}")
        chunks, total = [], 0
        while total <= limit:
            chunk = os.read(fd, min(1 << 16, limit + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
    except OSError as exc:
        raise fail(_os_reason(exc)) from None
    finally:
        os.close(fd)
    if total > limit:
        raise fail(f"is larger than {_size(limit)}; expected {expected}")
    return InputFile(path=p, data=b"".join(chunks), dev=st.st_dev, ino=st.st_ino)


# strings and comments (where brackets do not count), or one bracket
_TOML_TOKENS = re.compile(r'"""(?:[^\\]|\\.)*?"""|\'\'\'.*?\'\'\'|"(?:[^"\\\n]|\\.)*"'
                          r"|'[^'\n]*'|#[^\n]*|[\[\]{}]", re.S)
_JSON_TOKENS = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{}]', re.S)


def check_nesting(text: str, *, syntax: str, fail: Callable[[str], InputError],
                  limit: int = MAX_NESTING) -> None:
    """Refuse TOML (``syntax="toml"``) or JSON text nested deeper than ``limit``.

    Counts ``[``/``{`` outside strings and comments, so a recursive parser never sees
    input that could overflow its recursion (``{"a": [[[[...]]]]}`` 100,000 deep).
    """
    tokens = _TOML_TOKENS if syntax == "toml" else _JSON_TOKENS
    depth = 0
    for m in tokens.finditer(text):
        c = m.group()
        if c in "[{":
            depth += 1
            if depth > limit:
                raise fail(f"nested deeper than {limit} levels (line"
                           f" {text.count(chr(10), 0, m.start()) + 1})")
        elif c in "]}":
            depth = max(depth - 1, 0)


# --------------------------------------------------------------------------- output
def _identities(inputs: Inputs | None) -> list[tuple[str, str, os.stat_result | None]]:
    out: list[tuple[str, str, os.stat_result | None]] = []
    for label, path in (inputs or {}).items():
        if path is None:
            continue
        try:
            st: os.stat_result | None = os.stat(path)
        except (OSError, ValueError):
            st = None
        out.append((label, os.path.realpath(path), st))
    return out


def _same_as_input(target: str, st: os.stat_result | None,
                   inputs: Inputs | None) -> str | None:
    real = os.path.realpath(target)
    for label, in_real, in_st in _identities(inputs):
        if in_real == real or (st is not None and in_st is not None
                               and os.path.samestat(st, in_st)):
            return label
    return None


def check_output_file(path: str | os.PathLike[str], *, option: str = "-o",
                      inputs: Inputs | None = None) -> bool:
    """Check that ``path`` may be written; return whether it exists (to be overwritten).

    Raises
    ------
    OptionError
        Naming ``option``: an overlong name or path, a name ending in ``/`` (a folder), a
        missing parent folder or one this process may not write in, a folder, device,
        FIFO, socket or dangling link as target, a file this process may not write, or
        one of ``inputs`` as target.
    """
    text = spelled(path)
    p = Path(text)

    def fail(why: str) -> OptionError:
        return OptionError(option, f"{_show(text)} {why}")

    _check_names(path, fail)
    if _names_folder(text):
        raise fail("ends in '/', which names a folder; give a file name")
    parent = p.parent if str(p.parent) else Path(".")
    try:
        if not stat.S_ISDIR(os.stat(parent).st_mode):
            raise OptionError(option, f"{_show(str(parent))} is not a folder")
    except (OSError, ValueError):
        raise OptionError(option, f"folder {_show(str(parent))} does not exist") from None
    try:
        lst = os.lstat(p)
    except FileNotFoundError:
        label = _same_as_input(str(p), None, inputs)  # another output of the command, not
        if label is not None:                         # written yet ("-o a.csv --plot a.csv")
            raise fail(f"is also {label}; give each output its own file") from None
        _check_writable_folder(parent, option, text)
        return False
    except (OSError, ValueError) as exc:
        raise fail(f"cannot be written ({getattr(exc, 'strerror', None) or exc})") from None
    st = lst
    if stat.S_ISLNK(lst.st_mode):
        try:
            st = os.stat(p)
        except OSError:
            raise fail("is a dangling or looping symbolic link; give a file name") from None
    if stat.S_ISDIR(st.st_mode):
        raise fail("is a folder; give a file name")
    if not stat.S_ISREG(st.st_mode):
        link = " (through a symbolic link)" if stat.S_ISLNK(lst.st_mode) else ""
        raise fail(f"is {_kind(st.st_mode)}{link}, not a regular file; refusing to replace it")
    label = _same_as_input(str(p), st, inputs)
    if label is not None:
        raise fail(f"is the command's input {label}; write the output to another file")
    if not os.access(p, os.W_OK, effective_ids=_EFFECTIVE):
        raise fail("is read-only (no permission to write it); refusing to replace it")
    folder = Path(os.path.realpath(p)).parent if stat.S_ISLNK(lst.st_mode) else parent
    _check_writable_folder(folder, option, text)
    return True


def _check_writable_folder(folder: Path, option: str, text: str) -> None:
    if not _may_write(folder):
        raise OptionError(option, f"{_show(text)} cannot be written: no permission to write"
                          f" in the folder {_show(str(folder))}")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _write_new(path: Path, raw: bytes, fail: Callable[[str], InputError]) -> None:
    """Create ``path`` (which must not exist) with ``raw``, mode as for a new file."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0),
                     0o666 & ~_umask())
    except OSError as exc:
        raise fail(f"cannot write {str(path)!r} ({exc.strerror})") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)
    except OSError as exc:
        raise fail(f"cannot write {str(path)!r} ({exc.strerror})") from None


def write_file(path: str | os.PathLike[str], data: str | bytes, *, option: str = "-o",
               inputs: Inputs | None = None) -> bool:
    """Write ``data`` atomically to ``path`` under the output policy.

    Stages a temporary file in the target's folder and renames it over the target (a
    symbolic link to a regular file is written through: its target is replaced).
    Returns whether an existing file was overwritten.  A failure leaves no file behind.
    """
    p = Path(path)
    existed = check_output_file(p, option=option, inputs=inputs)
    target = Path(os.path.realpath(p)) if existed and p.is_symlink() else p
    folder = target.parent if str(target.parent) else Path(".")
    raw = data.encode("utf-8") if isinstance(data, str) else data
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{target.name[:200]}.", suffix=".tmp")
    except OSError as exc:
        raise OptionError(option, f"cannot write in {str(folder)!r} ({exc.strerror})") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            os.fchmod(fh.fileno(), 0o666 & ~_umask())  # mkstemp's 0600 is for secrets
            fh.write(raw)
        os.replace(tmp, target)
    except OSError as exc:
        raise OptionError(option, f"cannot write {str(p)!r} ({exc.strerror})") from None
    finally:
        Path(tmp).unlink(missing_ok=True)
    return existed


# --------------------------------------------------------------------------- folders
def _inside(child: str, folder: str) -> bool:
    return child == folder or child.startswith(folder.rstrip(os.sep) + os.sep)


def check_output_dir(folder: str | os.PathLike[str], *, option: str = "-o",
                     inputs: Inputs | None = None) -> bool:
    """Check that the folder ``folder`` may be (re)built; return whether it exists.

    Its parents are created on write.  Refused: an overlong name or path, a dangling or
    looping symbolic link on the path, an existing non-folder (a file, device, ...), a
    folder that holds one of ``inputs`` or the current working folder, one with
    sub-folders or special files (balbot would have to carry them over), a folder this
    process may not write or whose parent it may not write (the swap needs both), or a
    missing folder whose nearest existing ancestor it may not write.
    """
    text = spelled(folder)
    p = Path(text)

    def fail(why: str) -> OptionError:
        return OptionError(option, f"{_show(text)} {why}")

    _check_names(folder, fail)
    link = _dangling_link(text)
    if link is not None:
        where = "is" if os.path.normpath(link) == os.path.normpath(text) else \
            f"cannot be created: {_show(link)} is"
        raise fail(f"{where} a dangling or looping symbolic link; balbot does not create"
                   " the folder it points to")
    if p.name in ("", ".", ".."):
        p = Path(os.path.realpath(p))
    real = os.path.realpath(p)
    for label, in_real, _ in _identities(inputs):
        if _inside(in_real, real):
            raise fail(f"holds the command's input {label}; write the output to another"
                       " folder")
    if _inside(os.path.realpath(os.getcwd()), real):
        raise fail("is (or holds) the current folder; give a folder below it")
    ancestor = Path(real)
    while not os.path.lexists(ancestor):
        ancestor = ancestor.parent
    try:
        st = os.stat(ancestor)
    except OSError as exc:
        raise fail(f"cannot be created ({exc.strerror})") from None
    if not stat.S_ISDIR(st.st_mode):
        what = "exists and is not a folder" if str(ancestor) == real else \
            f"cannot be created: {_show(str(ancestor))} is not a folder"
        raise fail(what)
    if str(ancestor) != real:
        if not _may_write(ancestor):
            raise fail(f"cannot be created: no permission to write in {_show(str(ancestor))}")
        return False
    if not _may_write(real):
        raise fail("is read-only (no permission to write in it); refusing to replace it")
    parent = os.path.dirname(real)
    if not _may_write(parent):
        raise fail(f"cannot be replaced: no permission to write in its folder"
                   f" {_show(parent)} (balbot swaps in a complete new folder)")
    try:
        pst = os.stat(parent)
    except OSError as exc:
        raise fail(f"cannot be replaced ({exc.strerror})") from None
    euid = os.geteuid() if hasattr(os, "geteuid") else 0
    if pst.st_mode & stat.S_ISVTX and euid != 0 and euid not in (st.st_uid, pst.st_uid):
        raise fail(f"belongs to another user in the sticky folder {_show(parent)}; it"
                   " cannot be replaced")
    try:
        entries = list(os.scandir(real))
    except OSError as exc:
        raise fail(f"cannot be read ({exc.strerror})") from None
    for entry in entries:
        if not entry.is_file(follow_symlinks=False):
            kind = "a folder" if entry.is_dir(follow_symlinks=False) else "not a regular file"
            raise OptionError(option, f"{_show(entry.path)} is {kind}; balbot replaces a"
                              " folder of regular files only: give an empty or new folder")
    return True


def _exchange(a: str, b: str) -> bool:
    """Atomically swap two paths (Linux ``renameat2(RENAME_EXCHANGE)``); False if unsupported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    rc = renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), b)


def _staging_prefix(name: str) -> str:
    return f".{name[:200]}.balbot-"


def _remove_stale(parent: str, name: str) -> None:
    """Clean up after a run killed next to ``parent/name``: put back an old folder that
    was renamed aside (only without an atomic exchange, when the target is missing) and
    remove every other staging folder."""
    prefix = _staging_prefix(name)
    real = os.path.join(parent, name)
    try:
        entries = sorted((e for e in os.scandir(parent)
                          if e.name.startswith(prefix) and e.is_dir(follow_symlinks=False)),
                         key=lambda e: e.name)
    except OSError:
        return
    for entry in entries:
        if entry.name.startswith(prefix + "old-") and not os.path.lexists(real) \
                and any(os.scandir(entry.path)):
            os.rename(entry.path, real)
        else:
            shutil.rmtree(entry.path, ignore_errors=True)


def _keep_mode_and_owner(stage: str, real: str) -> None:
    """Give the new folder the old one's permission bits and (root only) its owner."""
    try:
        st = os.stat(real)
        if hasattr(os, "geteuid") and os.geteuid() == 0 and \
                (st.st_uid, st.st_gid) != (os.geteuid(), os.getegid()):
            os.chown(stage, st.st_uid, st.st_gid)
        os.chmod(stage, stat.S_IMODE(st.st_mode))
    except OSError:
        pass


def write_dir(folder: str | os.PathLike[str], files: Mapping[str, str | bytes], *,
              option: str = "-o", inputs: Inputs | None = None) -> bool:
    """Replace the folder ``folder`` by one holding ``files``, all or nothing.

    Steps: build every file in a hidden sibling staging folder (regular files of an
    existing folder that ``files`` does not replace are carried over as hard links), then
    swap it with the old folder in one atomic exchange (or: rename old aside, rename new
    in, rename old back on failure), then remove the old folder.  Returns whether the
    folder existed.
    """
    p = Path(folder)
    real = os.path.realpath(p)
    parent, name = os.path.dirname(real), os.path.basename(real)
    if len(os.fsencode(name)) <= MAX_NAME_BYTES and _may_write(parent):
        try:
            _remove_stale(parent, name)
        except OSError:
            pass
    existed = check_output_dir(folder, option=option, inputs=inputs)

    def fail(why: str) -> OptionError:
        return OptionError(option, why)

    for fname in files:
        if os.sep in fname or fname in ("", ".", ".."):
            raise ValueError(f"not a file name: {fname!r}")
    try:
        os.makedirs(parent, exist_ok=True)
    except OSError as exc:
        raise fail(f"cannot create folder {parent!r} ({exc.strerror})") from None
    stage: str | None  # None once moved into place (the finally removes what is left)
    try:
        stage = tempfile.mkdtemp(dir=parent, prefix=_staging_prefix(name) + "new-")
    except OSError as exc:
        raise fail(f"cannot write in {parent!r} ({exc.strerror})") from None
    old: str | None = None
    try:
        os.chmod(stage, 0o777 & ~_umask())
        for fname, data in files.items():
            raw = data.encode("utf-8") if isinstance(data, str) else data
            _write_new(Path(stage) / fname, raw, fail)
        if not existed:
            try:
                os.rename(stage, real)
            except OSError as exc:
                raise fail(f"cannot create folder {str(p)!r} ({exc.strerror})") from None
            stage = None
            return False
        for entry in os.scandir(real):
            if entry.name not in files and entry.is_file(follow_symlinks=False):
                try:
                    os.link(entry.path, os.path.join(stage, entry.name))
                except OSError:
                    try:
                        shutil.copy2(entry.path, os.path.join(stage, entry.name))
                    except OSError as exc:
                        raise fail(f"cannot carry over {_show(entry.path)} into the new"
                                   f" folder ({exc.strerror})") from None
        _keep_mode_and_owner(stage, real)
        try:
            if _exchange(stage, real):
                old, stage = stage, None
            else:
                old = tempfile.mkdtemp(dir=parent, prefix=_staging_prefix(name) + "old-")
                os.rename(real, old)  # replaces the empty folder `old`
                try:
                    os.rename(stage, real)
                except BaseException:
                    os.rename(old, real)
                    old = None
                    raise
                stage = None
        except OSError as exc:
            raise fail(f"cannot replace folder {str(p)!r} ({exc.strerror})") from None
        return True
    finally:
        for leftover in (stage, old):
            if leftover is not None:
                shutil.rmtree(leftover, ignore_errors=True)
