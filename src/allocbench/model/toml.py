"""The TOML input files (scenario files and sweep files): parsing, and a validator that collects every
problem at once.

`Table` reads one TOML table with typed accessors (number, string, boolean, array, table, tables);
each accessor records a problem 'key.path: message' instead of raising, remembers which keys were read,
and `Table.finish` reports every key that was present but never read ("unknown key", with the closest
valid key suggested): a typo must not pass silently. The caller raises one ProblemsError listing them
all. `notice` collects non-fatal remarks (plausibility warnings) the same way.
"""

from __future__ import annotations

import difflib
import errno
import json
import math
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

MISSING = object()  # a key that is absent (distinct from any TOML value)
INT64_MAX = 2**63 - 1
FLOAT_MAX = 1.7976931348623157e308
# Input caps: refused with a message before anything large is read or built.
MAX_FILE_BYTES = 16 * 1024**2  # an input TOML file (scenario, vehicle, sweep, suite): checked by stat
MAX_NESTING = 32  # arrays and tables inside one another (the bundled files need 5)
# Every real number of an input file is within +-MAGNITUDE_MAX in its SI unit: beyond any underwater
# vehicle (the largest submarines displace about 5e7 kg; 1e9 s is 32 years), and small enough that
# products of a few such numbers in the dynamics stay finite (1e308 kg would overflow to inf).
MAGNITUDE_MAX = 1e9


class ProblemsError(ValueError):
    """Invalid input: `problems` lists every problem, one per line, `source` names the file (the CLI
    prints them all and exits 2)."""

    def __init__(self, problems: list[str], source: str | None = None):
        self.problems = list(problems)
        self.source = source
        head = f"{source}: " if source else ""
        plural = "s" if len(self.problems) != 1 else ""
        super().__init__(f"{head}{len(self.problems)} problem{plural}\n" + "\n".join(self.problems))


class Table:
    """Typed access to one TOML table; remembers which keys were read, collects problems."""

    def __init__(self, data: Any, path: str, problems: list[str], notices: list[str] | None = None):
        self.path = path
        self.problems = problems
        self.notices = [] if notices is None else notices  # plausibility warnings, 'key.path: message'
        self.ok = isinstance(data, dict)
        if data is not None and not self.ok:
            self.error(None, f"expected a table, got {type_name(data)}")
        self.data: dict = data if self.ok else {}
        self.read: set[str] = set()

    def key(self, name: str | None) -> str:
        if name is None:
            return self.path or "(top level)"
        name = key_text(name)
        return f"{self.path}.{name}" if self.path else name

    def error(self, name: str | None, message: str) -> None:
        self.problems.append(f"{self.key(name)}: {message}")

    def notice(self, name: str | None, message: str) -> None:
        self.notices.append(f"{self.key(name)}: {message}")

    def raw(self, name: str, required: bool = False) -> Any:
        self.read.add(name)
        if name not in self.data:
            if required:
                self.error(name, "required key is missing")
            return MISSING
        return self.data[name]

    def number(
        self,
        name: str,
        default: Any = MISSING,
        *,
        required: bool = False,
        positive: bool = False,
        nonnegative: bool = False,
        integer: bool = False,
        maximum: float | None = None,
        unit: str = "",
        capped: bool = True,
    ) -> Any:
        """The number at `name`; with `maximum`, at most that (`unit` names its unit in the message).
        A real number (not `integer`) is also within +-MAGNITUDE_MAX unless not `capped` (the caller
        checks a range of its own)."""
        value = self.raw(name, required)
        if value is MISSING:
            return None if default is MISSING else default
        ok = isinstance(value, int) if integer else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok:
            self.error(name, f"expected {'an integer' if integer else 'a number'}, got {type_name(value)}")
            return None
        if maximum is not None and value > maximum:  # before the integer range: the real limit is named
            self.error(name, f"must be at most {maximum:g}{' ' + unit if unit else ''}, got {value}")
            return None
        if integer and abs(value) > INT64_MAX:
            self.error(name, f"must be at most {INT64_MAX} in magnitude, got {value}")
            return None
        if not integer and isinstance(value, int) and abs(value) > FLOAT_MAX:
            # TOML integers are unbounded here; float() overflows
            value = math.inf if value > 0 else -math.inf
        if not math.isfinite(value):
            self.error(name, "must be finite")
            return None
        if capped and not integer and abs(value) > MAGNITUDE_MAX:
            self.error(name, f"must be within ±{MAGNITUDE_MAX:g} (docs/scenario-format.md), got {value}")
            return None
        if positive and value <= 0:
            self.error(name, f"must be finite and > 0, got {value}")
            return None
        if nonnegative and value < 0:
            self.error(name, f"must be >= 0, got {value}")
            return None
        return value

    def string(
        self, name: str, default: Any = MISSING, *, required: bool = False, choices: tuple[str, ...] | None = None
    ) -> Any:
        value = self.raw(name, required)
        if value is MISSING:
            return None if default is MISSING else default
        if not isinstance(value, str):
            self.error(name, f"expected a string, got {type_name(value)}")
            return None
        if choices is not None and value not in choices:
            self.error(name, f"unknown value {value!r}; expected one of {', '.join(choices)}" + suggest(value, choices))
            return None
        return value

    def boolean(self, name: str, default: bool) -> bool:
        value = self.raw(name)
        if value is MISSING:
            return default
        if not isinstance(value, bool):
            self.error(name, f"expected true or false, got {type_name(value)}")
            return default
        return value

    def array(
        self,
        name: str,
        shapes: tuple[tuple[int, ...], ...],
        default: Any = MISSING,
        *,
        required: bool = False,
        nonnegative: bool = False,
        bound: float | None = None,
        capped: bool = True,
    ) -> np.ndarray | None:
        """A numeric array whose shape is one of `shapes` (e.g. ((3,), (3, 3))); with `bound`,
        every entry within [-bound, bound], else within +-MAGNITUDE_MAX unless not `capped` (a
        direction: normalised, its scale is free)."""
        value = self.raw(name, required)
        if value is MISSING:
            return None if default is MISSING else np.array(default, dtype=float)
        arr = numeric_array(value)
        if arr is None:
            self.error(name, f"expected {shape_text(shapes)}, got {describe(value)}")
            return None
        if arr.shape not in shapes:
            self.error(name, f"expected {shape_text(shapes)}, got {describe(value)}")
            return None
        if not np.all(np.isfinite(arr)):
            self.error(name, "all entries must be finite")
            return None
        if bound is None and capped and np.any(np.abs(arr) > MAGNITUDE_MAX):
            self.error(name, f"every entry must be within ±{MAGNITUDE_MAX:g} (docs/scenario-format.md)")
            return None
        if nonnegative and np.any(arr < 0):
            self.error(name, f"all entries must be >= 0, got {arr.tolist()}")
            return None
        if bound is not None and np.any(np.abs(arr) > bound):
            self.error(name, f"every entry must be within ±{bound:g}, got {arr.tolist()}")
            return None
        return arr

    def scalar_or_array(self, name: str, default: float, n: int = 6, **kw) -> np.ndarray | None:
        """A scalar (broadcast to n entries) or n numbers; `positive` / `nonnegative` apply to every entry."""
        value = self.data.get(name, MISSING)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            x = self.number(name, **kw)
            return None if x is None else np.full(n, float(x))
        arr = self.array(name, ((n,),), default=[default] * n, nonnegative=kw.get("nonnegative", False))
        if arr is not None and kw.get("positive") and np.any(arr <= 0):
            self.error(name, f"all entries must be > 0, got {arr.tolist()}")
            return None
        return arr

    def table(self, name: str, required: bool = False) -> Table:
        value = self.raw(name, required)
        return Table(None if value is MISSING else value, self.key(name), self.problems, self.notices)

    def tables(self, name: str, required: bool = False) -> list[Table]:
        value = self.raw(name, required)
        if value is MISSING:
            return []
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            self.error(name, f"expected an array of tables ([[{self.key(name)}]]), got {type_name(value)}")
            return []
        if required and not value:
            self.error(name, "needs at least one entry")
        return [Table(v, f"{self.key(name)}[{i}]", self.problems, self.notices) for i, v in enumerate(value)]

    def finish(self) -> None:
        """Report keys that were present but never read: typos must not pass silently."""
        for name in self.data:
            if name not in self.read:
                self.error(name, "unknown key" + suggest(name, sorted(self.read)))


BARE_KEY = re.compile(r"[A-Za-z0-9_:+-]+(\[[0-9]+\])*")


def key_text(name: Any) -> str:
    """A key as it appears in a key path: bare when TOML would allow it, else quoted (one line)."""
    name = str(name)
    return name if BARE_KEY.fullmatch(name) else json.dumps(name)


def type_name(value: Any) -> str:
    """The TOML type of a value, for messages ("an integer", "a table", ...)."""
    return {
        bool: "a boolean",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "an array",
        dict: "a table",
    }.get(type(value), type(value).__name__)


def suggest(name: str, candidates) -> str:
    """ " (did you mean 'x'?)" for the closest candidate, or ""."""
    close = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def numeric_array(value: Any) -> np.ndarray | None:
    """A TOML array of numbers (nested for a matrix) as floats; None if it holds anything else, an empty
    3-d array if it is ragged (so that no expected shape matches)."""

    def ok(v):
        if isinstance(v, list):
            return all(ok(x) for x in v)
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    def clamp(v):  # integers beyond float range become +-inf: "must be finite" reports them
        if isinstance(v, list):
            return [clamp(x) for x in v]
        return (math.inf if v > 0 else -math.inf) if isinstance(v, int) and abs(v) > FLOAT_MAX else v

    if not isinstance(value, list) or not ok(value):
        return None
    try:
        return np.array(clamp(value), dtype=float)
    except ValueError:  # ragged
        return np.empty((0, 0, 0))


def describe(value: Any) -> str:
    """What a value is, for "expected ..., got ..." messages ("3 numbers", "2 rows of lengths [3, 4]")."""
    if isinstance(value, list):
        if value and all(isinstance(v, list) for v in value):
            return f"{len(value)} rows of lengths {[len(v) for v in value]}"
        return f"{len(value)} number{'s' if len(value) != 1 else ''}"
    return type_name(value)


def shape_text(shapes: tuple[tuple[int, ...], ...]) -> str:
    """Accepted array shapes in words ("3 numbers or a 3x3 matrix")."""
    parts = [f"{s[0]} numbers" if len(s) == 1 else f"a {s[0]}x{s[1]} matrix" for s in shapes]
    return " or ".join(parts)


INVISIBLE_CATEGORIES = ("Cc", "Cf", "Cs", "Zl", "Zp")  # controls, format (bidi, zero-width), separators
INVISIBLE = frozenset("\u115f\u1160\u3164\uffa0")  # Hangul fillers: letters that print as nothing


def invisible_characters(text: str) -> list[str]:
    """The characters of `text` that print as nothing or reorder what follows (Unicode categories
    Cc, Cf, Cs, Zl, Zp and the Hangul fillers), as `U+XXXX NAME`, each once."""
    import unicodedata

    bad = dict.fromkeys(c for c in text if unicodedata.category(c) in INVISIBLE_CATEGORIES or c in INVISIBLE)
    return [f"U+{ord(c):04X} {unicodedata.name(c, 'control')}" for c in bad]


def name_problem(name: str) -> str | None:
    """Why `name` cannot be shown as a name (it has invisible or control characters), or None."""
    bad = invisible_characters(name)
    return f"must not contain control or invisible characters, got {name!r} ({', '.join(bad)})" if bad else None


def folder_name_problem(name: str) -> str | None:
    """Why `name` cannot name a results folder (it becomes results/<name>/), or None."""
    if not name.strip():
        return "must not be empty (it names the results folder)"
    control = any(ord(c) < 32 or ord(c) == 127 for c in name)
    if name in (".", "..") or any(c in name for c in "/\\") or control:
        return f"must be usable as a folder name (no '/', '\\', control characters; not '.' or '..'), got {name!r}"
    why = name_problem(name)
    if why:
        return why
    if name.startswith("."):
        return f"must not start with '.' (it names the results folder, which would be hidden), got {name!r}"
    if len(name.encode("utf-8", "surrogatepass")) > 200:
        return f"must be at most 200 bytes long (it names the results folder), got {len(name)} characters"
    return None


def read_text_capped(path: Path) -> str:
    """The UTF-8 text of an input file; OSError (strerror says why) for a file over MAX_FILE_BYTES, from
    its size by stat, before a byte is read."""
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        why = f"{size} bytes is over the limit of {MAX_FILE_BYTES} bytes for an input file"
        raise OSError(errno.EFBIG, why, str(path))
    return path.read_text(encoding="utf-8")


def read_toml_file(path: Path, error: type = ProblemsError) -> dict:
    """read_text_capped then parse_toml (OSError and UnicodeDecodeError pass through)."""
    return parse_toml(read_text_capped(Path(path)), str(path), error)


def nesting_problem(data: Any) -> str | None:
    """'key.path: ...' for the first value nested deeper than MAX_NESTING arrays and tables, or None."""
    stack: list[tuple[Any, str, int]] = [(data, "", 0)]
    while stack:
        value, path, depth = stack.pop()
        if depth > MAX_NESTING:
            return f"{path}: arrays or tables nested too deeply (more than {MAX_NESTING} levels)"
        items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
        for k, v in items:
            if isinstance(v, (dict, list)):
                key = f"{path}[{k}]" if isinstance(value, list) else (f"{path}.{key_text(k)}" if path else key_text(k))
                stack.append((v, key, depth + 1))
    return None


def parse_toml(text: str, source: str | None = None, error: type = ProblemsError) -> dict:
    """The TOML document as a dict; a syntax error (with its line) raises `error([message], source)`,
    and so do a leading byte-order mark (TOML is plain UTF-8; tomllib would call it a syntax error), a
    text over MAX_FILE_BYTES and nesting deeper than MAX_NESTING."""
    if len(text) > MAX_FILE_BYTES:
        raise error([f"{len(text)} characters is over the limit of {MAX_FILE_BYTES} for an input file"], source)
    if text.startswith("\ufeff"):
        raise error(
            ["starts with a UTF-8 byte-order mark: remove the byte-order mark (TOML files are plain UTF-8)"], source
        )
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error([f"TOML syntax error: {exc}"], source) from None
    except RecursionError:
        raise error([f"arrays or tables nested too deeply (more than {MAX_NESTING} levels)"], source) from None
    why = nesting_problem(data)
    if why:
        raise error([why], source)
    return data


def read_header(top: Table, schema_version: int, kind: str = "") -> tuple[str | None, bool]:
    """The `schema` (must equal schema_version; `kind` names the file in the message, e.g. "sweep ")
    and `name` (required, usable as a folder name) keys of a file's top table: (name, name usable)."""
    schema = top.raw("schema", required=True)
    if schema is not MISSING and (schema != schema_version or isinstance(schema, bool)):
        top.error("schema", f"unsupported schema {schema!r}; this allocbench reads {kind}schema {schema_version}")
    name = top.string("name", required=True)
    why = folder_name_problem(name) if name is not None else None
    if why:
        top.error("name", why)
    return name, name is not None and not why


def without_echoes(problems: list[str], data: dict, sections: tuple[str, ...]) -> list[str]:
    """A required section that is missing or not a table is one problem, not one per key inside it."""
    out = list(problems)
    for section in sections:
        if isinstance(data.get(section), dict):
            continue
        head = [p for p in out if p.startswith(f"{section}: ")][:1]
        inside = (f"{section}: ", f"{section}.")
        out = [p for p in out if p in head or not p.startswith(inside)]
    return out
