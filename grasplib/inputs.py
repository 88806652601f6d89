"""Bounded, typed reading of every input file (meshes, captures, mappings, manifests, task files).

Every reader goes through here so that a hostile or mistaken input is refused with one
:class:`~grasplib.errors.InputError` naming the file, instead of hanging, exhausting memory or raising a
stray exception:

- **regular files only**: symlinks are resolved and the target checked; directories, FIFOs, sockets and
  devices (``/dev/zero``) are refused before anything is read; the size is checked before reading and
  the read itself is bounded (a file growing while read is refused too);
- **size and depth limits** (``Params.input_max_bytes``, ``input_max_text_bytes``, ``input_max_depth``,
  ``input_max_digits``, ``input_max_text``; see :func:`use_limits` to change them for a block of code);
- **JSON**: duplicate keys refused, nesting depth checked before parsing (no ``RecursionError``),
  integer literals longer than ``input_max_digits`` refused; ``NaN`` / ``Infinity`` are passed through
  so that the reader can name the field (every reader refuses non-finite numbers itself);
- **TOML**: parse errors, Python's own integer-size refusal and nesting beyond the limit are one error;
  non-finite floats and absurd integers are refused wherever they appear;
- **text**: UTF-8 with or without a BOM; NUL and other control characters, lone surrogates (from JSON
  ``\\ud800`` escapes) and over-long strings are refused; text is NFC-normalised;
- **typed values**: :func:`get_bool` takes only true booleans, :func:`get_number` refuses booleans
  (``radius = true`` is not 1.0), non-finite values and values outside the stated range.
"""
from __future__ import annotations

import contextlib
import contextvars
import json
import math
import os
import stat
import unicodedata
from dataclasses import dataclass
from pathlib import Path

from .errors import InputError
from .params import DEFAULT


@dataclass(frozen=True)
class Limits:
    """The bounds applied to inputs (see the ``input_*`` fields of :class:`grasplib.params.Params`)."""

    max_bytes: int = DEFAULT.input_max_bytes
    max_text_bytes: int = DEFAULT.input_max_text_bytes
    max_depth: int = DEFAULT.input_max_depth
    max_digits: int = DEFAULT.input_max_digits
    max_text: int = DEFAULT.input_max_text
    mesh_min_size: float = DEFAULT.mesh_min_size
    mesh_max_size: float = DEFAULT.mesh_max_size
    hand_reach: float = DEFAULT.hand_reach

    @classmethod
    def from_params(cls, params) -> "Limits":
        return cls(max_bytes=int(params.input_max_bytes), max_text_bytes=int(params.input_max_text_bytes),
                   max_depth=int(params.input_max_depth), max_digits=int(params.input_max_digits),
                   max_text=int(params.input_max_text), mesh_min_size=float(params.mesh_min_size),
                   mesh_max_size=float(params.mesh_max_size), hand_reach=float(params.hand_reach))


_limits: contextvars.ContextVar[Limits | None] = contextvars.ContextVar("grasplib_input_limits", default=None)


def limits() -> Limits:
    """The limits in force (those of :func:`use_limits`, else the defaults of ``Params``)."""
    lim = _limits.get()
    if lim is None:
        lim = Limits.from_params(DEFAULT)
    return lim


@contextlib.contextmanager
def use_limits(params):
    """Apply the ``input_*`` limits of ``params`` to every read inside the ``with`` block."""
    token = _limits.set(Limits.from_params(params))
    try:
        yield
    finally:
        _limits.reset(token)


# --- files ---------------------------------------------------------------------------------------------

def check_regular_file(path, what: str = "file", max_bytes: int | None = None) -> Path:
    """The resolved path of an existing regular file no larger than ``max_bytes``.

    Raises
    ------
    InputError
        missing, a directory, a FIFO / socket / device (also behind a symlink), a dangling symlink, or
        too large.
    """
    p = Path(path)
    try:
        st = os.stat(p)  # follows symlinks: the target is what would be read
    except FileNotFoundError:
        dangling = os.path.islink(p)
        raise InputError(f"{what} not found" + (" (a symlink to a missing file)" if dangling else ""),
                         path=str(p)) from None
    except OSError as e:
        raise InputError(f"cannot read {what}: {e.strerror or e}", path=str(p)) from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{what} is a directory, not a file", path=str(p))
    if not stat.S_ISREG(st.st_mode):
        kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode)
                else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "not a regular file")
        target = f" (symlink to {os.path.realpath(p)})" if os.path.islink(p) else ""
        raise InputError(f"{what} is {kind}{target}: only regular files are read", path=str(p))
    limit = limits().max_bytes if max_bytes is None else max_bytes
    if st.st_size > limit:
        raise InputError(f"{what} has {st.st_size} bytes, more than the limit of {limit} "
                         f"(Params.input_max_bytes / input_max_text_bytes)", path=str(p))
    return p


def read_bytes(path, what: str = "file", max_bytes: int | None = None) -> bytes:
    """The bytes of a regular file (see :func:`check_regular_file`), reading at most the limit."""
    limit = limits().max_bytes if max_bytes is None else max_bytes
    p = check_regular_file(path, what, limit)
    try:
        # O_NONBLOCK: if the file was swapped for a FIFO after the check, open must not hang
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
                raise InputError(f"{what} is not a regular file", path=str(p))
            data = f.read(limit + 1)
    except OSError as e:
        raise InputError(f"cannot read {what}: {e.strerror or e}", path=str(p)) from None
    if len(data) > limit:
        raise InputError(f"{what} grew past the limit of {limit} bytes while being read", path=str(p))
    return data


def decode_text(data: bytes, path, what: str = "file") -> str:
    """UTF-8 text (a BOM is dropped); NUL bytes and invalid UTF-8 are refused, line ends kept."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise InputError(f"{what} is not UTF-8 text (byte {e.start}, line {line})", path=str(path)) from None
    nul = text.find("\x00")
    if nul >= 0:
        raise InputError(f"{what} contains a NUL character (line {text.count(chr(10), 0, nul) + 1}): not a "
                         f"text file", path=str(path))
    return text


def read_text(path, what: str = "file", max_bytes: int | None = None) -> str:
    """A bounded text file as str (see :func:`read_bytes`, :func:`decode_text`)."""
    lim = limits().max_text_bytes if max_bytes is None else max_bytes
    return decode_text(read_bytes(path, what, lim), path, what)


# --- text values ---------------------------------------------------------------------------------------

_ALLOWED_CONTROLS = {"\t", "\n", "\r"}


def clean_text(s, where: str, path=None, *, multiline: bool = False, allow_empty: bool = True) -> str:
    """A text value of an input, checked and NFC-normalised.

    Refused: non-str, NUL and other control characters (tab and, when ``multiline``, newlines allowed),
    lone surrogates, more than ``Params.input_max_text`` characters.
    """
    if not isinstance(s, str):
        raise InputError(f"{where} must be text, got {type(s).__name__}", path=None if path is None else str(path))
    lim = limits().max_text
    p = None if path is None else str(path)
    if len(s) > lim:
        raise InputError(f"{where} is {len(s)} characters long, more than {lim}", path=p)
    for ch in s:
        o = ord(ch)
        if 0xD800 <= o <= 0xDFFF:
            raise InputError(f"{where} contains a lone surrogate (U+{o:04X}): not valid Unicode text", path=p)
        if (o < 0x20 or 0x7F <= o < 0xA0) and not (ch == "\t" or (multiline and ch in _ALLOWED_CONTROLS)):
            name = "NUL" if o == 0 else f"control character U+{o:04X}"
            raise InputError(f"{where} contains a {name}", path=p)
    s = unicodedata.normalize("NFC", s)
    if not allow_empty and not s.strip():
        raise InputError(f"{where} is empty", path=p)
    return s


# --- JSON ----------------------------------------------------------------------------------------------

def json_depth(text: str) -> int:
    """Deepest nesting of ``[`` / ``{`` in JSON text (strings skipped), in one linear pass."""
    depth = best = 0
    i, n = 0, len(text)
    in_str = False
    while i < n:
        c = text[i]
        if in_str:
            if c == "\\":
                i += 2
                continue
            if c == '"':
                in_str = False
        elif c == '"':
            in_str = True
        elif c in "[{":
            depth += 1
            best = max(best, depth)
        elif c in "]}":
            depth -= 1
        i += 1
    return best


def _walk_check(value, path, where: str, lim: Limits) -> None:
    """Iteratively check every string of a parsed document (keys too) and every number's size."""
    stack = [(value, where, 0)]
    while stack:
        v, w, d = stack.pop()
        if d > lim.max_depth:
            raise InputError(f"nested deeper than {lim.max_depth} levels at {w} (Params.input_max_depth)",
                             path=str(path))
        if isinstance(v, dict):
            for k, x in v.items():
                clean_text(k, f"key {k[:40]!r} in {w}", path)
                stack.append((x, f"{w}.{k}", d + 1))
        elif isinstance(v, list):
            stack.extend((x, f"{w}[{i}]", d + 1) for i, x in enumerate(v))
        elif isinstance(v, str):
            clean_text(v, w, path, multiline=True)
        elif isinstance(v, bool):
            pass
        elif isinstance(v, int):
            if abs(v) >= 10 ** lim.max_digits:
                raise InputError(f"{w}: integer {str(v)[:20]}... has {len(str(abs(v)))} digits, an absurd value "
                                 f"(more than {lim.max_digits})", path=str(path))


def loads_json(text: str, path, what: str = "JSON file"):
    """Parse JSON strictly: duplicate keys, nesting beyond the limit, absurdly long integers, lone
    surrogates and control characters in strings are refused (one InputError naming the file)."""
    lim = limits()
    d = json_depth(text)
    if d > lim.max_depth:
        raise InputError(f"{what} is nested {d} levels deep, more than {lim.max_depth} (Params.input_max_depth)",
                         path=str(path))

    def pairs(items):
        out = {}
        for k, v in items:
            if k in out:
                raise InputError(f"{what} has the key {k!r} twice in one object (one value would be lost)",
                                 path=str(path))
            out[k] = v
        return out

    def parse_int(s: str):
        if len(s.lstrip("-")) > lim.max_digits:
            raise InputError(f"{what} has an integer of {len(s.lstrip('-'))} digits, an absurd value "
                             f"(more than {lim.max_digits})", path=str(path))
        return int(s)

    def parse_float(s: str):
        if len(s) > 64:
            raise InputError(f"{what} has a number literal of {len(s)} characters", path=str(path))
        return float(s)

    try:
        doc = json.loads(text, object_pairs_hook=pairs, parse_int=parse_int, parse_float=parse_float)
    except InputError:
        raise
    except RecursionError:
        raise InputError(f"{what} is nested too deeply", path=str(path)) from None
    except ValueError as e:
        raise InputError(f"not valid JSON ({e})", path=str(path)) from None
    _walk_check(doc, path, "the document", lim)
    return doc


def load_json(path, what: str = "JSON file"):
    """Read and parse a JSON file with every bound of this module."""
    return loads_json(read_text(path, what), path, what)


# --- TOML ----------------------------------------------------------------------------------------------

def loads_toml(text: str, path, what: str = "TOML file") -> dict:
    """Parse TOML (tomllib) with the module's bounds: non-finite floats (``inf``, ``nan``), integers of more
    than ``input_max_digits`` digits, nesting beyond the limit and bad text are refused."""
    from . import _toml

    lim = limits()
    try:
        doc = _toml.loads(text)
    except _toml.TOMLDecodeError as e:
        raise InputError(f"not valid TOML ({e})", path=str(path)) from None
    except RecursionError:
        raise InputError(f"{what} is nested too deeply", path=str(path)) from None
    except ValueError as e:  # Python's int max-str-digits guard: a 5000-digit integer
        raise InputError(f"{what} holds an absurd value ({e})", path=str(path)) from None
    _walk_check(doc, path, "the document", lim)
    stack = [(doc, "")]
    while stack:
        v, w = stack.pop()
        if isinstance(v, dict):
            stack.extend((x, f"{w}.{k}" if w else str(k)) for k, x in v.items())
        elif isinstance(v, list):
            stack.extend((x, f"{w}[{i}]") for i, x in enumerate(v))
        elif isinstance(v, float) and not math.isfinite(v):
            raise InputError(f"{w} = {v}: not a finite number", path=str(path))
    return doc


def load_toml(path, what: str = "TOML file") -> dict:
    """Read and parse a TOML file with every bound of this module."""
    return loads_toml(read_text(path, what), path, what)


# --- typed values --------------------------------------------------------------------------------------

def get_bool(v, where: str, path=None) -> bool:
    """A true boolean (``true`` / ``false``; not 1, "yes")."""
    if not isinstance(v, bool):
        raise InputError(f"{where} must be true or false, got {v!r}", path=None if path is None else str(path))
    return v


def get_number(v, where: str, path=None, *, lo: float = -math.inf, hi: float = math.inf,
               lo_open: bool = False, integer: bool = False) -> float:
    """A finite real number in ``[lo, hi]`` (``(lo, hi]`` when ``lo_open``); booleans are refused."""
    p = None if path is None else str(path)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"{where} must be a number, got {v!r}", path=p)
    if integer and not isinstance(v, int):
        raise InputError(f"{where} must be an integer, got {v!r}", path=p)
    if isinstance(v, int) and abs(v) >= 10 ** limits().max_digits:
        raise InputError(f"{where} is an absurd value ({len(str(abs(v)))} digits)", path=p)
    f = float(v)
    if not math.isfinite(f):
        raise InputError(f"{where} must be a finite number, got {v!r}", path=p)
    if f < lo or f > hi or (lo_open and f == lo):
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        raise InputError(f"{where} must be in {rng}, got {v!r}", path=p)
    return int(v) if integer else f


def check_depth(text: str, where: str, path=None, opening: str = "[{", closing: str = "]}") -> None:
    """Refuse text (a ``--region`` selector, a BVH hierarchy) nested deeper than the limit."""
    lim = limits().max_depth
    depth = best = 0
    for c in text:
        if c in opening:
            depth += 1
            if depth > best:
                best = depth
        elif c in closing:
            depth -= 1
    if best > lim:
        raise InputError(f"{where} is nested {best} levels deep, more than {lim} (Params.input_max_depth)",
                         path=None if path is None else str(path))
