"""Message definitions and type hashes, found the way rosbag2 finds them, plus typestores for decoding.

rosbag2's MCAP plugin stores, per type, the *raw* ``.msg`` text of the type followed by every dependency
(depth first, dependencies of a definition in sorted order, each only once) after a line of 80 ``=`` and
``MSG: pkg/Name``. We do the same from the ``share/<pkg>/msg/*.msg`` files of the installed interfaces, so
our bags carry byte-for-byte what ``ros2 bag record -s mcap`` would write. Where no .msg file is installed
we fall back to rosbags' typestore (:meth:`Typestore.generate_msgdef`), which produces a normalised but
equivalent text. Type hashes (RIHS01) come from the ``.json`` type descriptions next to the .msg files,
or from rosbags' ``hash_rihs01``; tests check that both agree.

No rclpy here: this module runs in pure cores and offline tools.
"""

from __future__ import annotations

import json
import os
import re
import struct
import sys
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lfo_learner.bag.errors import BagFormatError, UnknownTypeError

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

SEPARATOR = "=" * 80
#: Same pattern rosbag2_storage_mcap uses to find field types in a .msg text.
_MSG_FIELD_TYPE_RE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_TYPENAME_RE = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/(?:(msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$")
_PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string".split()
)
_MAX_DEPTH = 50


def normalize_type(type_name: str) -> str:
    """``pkg/Name`` or ``pkg/msg/Name`` to the canonical ``pkg/msg/Name``; UnknownTypeError if malformed."""
    m = _TYPENAME_RE.match(type_name.strip())
    if not m:
        raise UnknownTypeError(f"{type_name!r} is not a ROS type name (expected pkg/msg/Name)")
    pkg, ns, name = m.group(1), m.group(2) or "msg", m.group(3)
    return f"{pkg}/{ns}/{name}"


def share_dirs() -> list[Path]:
    """Install prefixes' ``share`` dirs searched for interface files, in priority order."""
    prefixes: list[str] = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes += [sys.prefix, "/opt/ros/jazzy"]
    out: list[Path] = []
    for p in prefixes:
        d = Path(p) / "share"
        if d.is_dir() and d not in out:
            out.append(d)
    return out


def _interface_file(pkg: str, ns: str, name: str, ext: str) -> Path | None:
    for share in share_dirs():
        f = share / pkg / ns / f"{name}{ext}"
        if f.is_file():
            return f
    return None


def _msg_dependencies(text: str, package: str) -> list[str]:
    deps: set[str] = set()
    for m in _MSG_FIELD_TYPE_RE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)  # std::set<std::string> order


def _full_text_from_share(type_name: str) -> str | None:
    """rosbag2's ``MessageDefinitionCache::get_full_text`` over the installed .msg files (None if missing)."""
    seen: set[str] = set()

    def load(resource: str) -> tuple[str, str]:
        m = _TYPENAME_RE.match(resource)
        if not m:
            raise LookupError(resource)
        pkg, ns, name = m.group(1), m.group(2) or "msg", m.group(3)
        f = _interface_file(pkg, ns, name, ".msg")
        if f is None:
            raise LookupError(resource)
        return f.read_text(encoding="utf-8"), pkg

    def append(resource: str, depth: int) -> str:
        if depth <= 0:
            raise LookupError(f"recursion too deep resolving {type_name}")
        text, pkg = load(resource)
        result = text
        for dep in _msg_dependencies(text, pkg):
            if dep not in seen:
                seen.add(dep)
                result += f"\n{SEPARATOR}\nMSG: {dep}\n" + append(dep, depth - 1)
        return result

    try:
        return append(type_name, _MAX_DEPTH)
    except (LookupError, OSError, UnicodeDecodeError):
        return None


@lru_cache(maxsize=1)
def jazzy_typestore() -> Typestore:
    """rosbags' built-in ROS 2 Jazzy typestore (shared, read-only use)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@lru_cache(maxsize=256)
def message_definition(type_name: str) -> tuple[str, str]:
    """(schema encoding, full definition text) of a type, as rosbag2 stores it in the MCAP schema record."""
    t = normalize_type(type_name)
    text = _full_text_from_share(t)
    if text is not None:
        return "ros2msg", text
    store = jazzy_typestore()
    if t in store.fielddefs:
        return "ros2msg", store.generate_msgdef(t, ros_version=2)[0]
    raise UnknownTypeError(
        f"no message definition for {t}: no share/{t.split('/')[0]}/msg/{t.split('/')[-1]}.msg under "
        f"{', '.join(str(d) for d in share_dirs()) or '(no install prefixes)'} and not in rosbags' Jazzy typestore"
    )


@lru_cache(maxsize=256)
def type_hash(type_name: str) -> str:
    """RIHS01 type hash (``RIHS01_<hex>``) of a type, as in ``topic_type_hash`` / ``type_description_hash``."""
    t = normalize_type(type_name)
    pkg, ns, name = t.split("/")
    f = _interface_file(pkg, ns, name, ".json")
    if f is not None:
        try:
            desc = json.loads(f.read_text(encoding="utf-8"))
            for entry in desc.get("type_hashes", []):
                if entry.get("type_name") == t:
                    return str(entry["hash_string"])
        except (OSError, ValueError, KeyError, TypeError):
            pass
    store = jazzy_typestore()
    if t in store.fielddefs:
        return store.hash_rihs01(t)
    raise UnknownTypeError(f"no type hash for {t}: no type description .json installed and not in rosbags' typestore")


def has_leading_stamp(type_name: str) -> bool:
    """True if the type's first field is a ``std_msgs/Header`` or a ``builtin_interfaces/Time``.

    For such types the stamp is the first int32 sec + uint32 nanosec right after the 4-byte CDR
    encapsulation header, so routers can read it without deserialising.
    """
    try:
        t = normalize_type(type_name)
    except UnknownTypeError:
        return False
    store = jazzy_typestore()
    fields = store.fielddefs.get(t)
    while fields and fields[1]:
        _name, desc = fields[1][0]
        if desc[0].name != "NAME":
            return False
        sub = desc[1]
        if sub == "builtin_interfaces/msg/Time":
            return True
        if sub == "std_msgs/msg/Header":
            return True
        fields = store.fielddefs.get(sub)
    return False


_TYPESTORE_CACHE: dict[tuple[tuple[str, str, str], ...], Typestore] = {}


def typestore_for(definitions: dict[str, tuple[str, str]]) -> Typestore:
    """A typestore that decodes a bag's messages from the bag's own definitions.

    ``definitions`` maps type name to (encoding, text) as stored in the bag. Types the bag does not define
    (e.g. sqlite3 bags without definitions) fall back to the Jazzy store. Cached by content, so reading
    many bags of the same robot builds (and code-generates) the store once.
    """
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    key = tuple(sorted((k, v[0], v[1]) for k, v in definitions.items()))
    cached = _TYPESTORE_CACHE.get(key)
    if cached is not None:
        return cached
    types: dict = {}
    jazzy = jazzy_typestore()
    for name, (encoding, text) in definitions.items():
        if not text:
            continue
        try:
            if encoding == "ros2msg":
                types.update(get_types_from_msg(text, normalize_type(name)))
            elif encoding in ("ros2idl", "omgidl"):
                if text.startswith(f"{SEPARATOR}\nIDL: "):
                    for part in text.split(f"{SEPARATOR}\n")[1:]:
                        _hdr, idl = part.split("\n", 1)
                        types.update(get_types_from_idl(idl))
                else:
                    types.update(get_types_from_idl(text))
        except Exception as exc:  # rosbags' TypesysError (and parser internals) on a damaged definition
            raise BagFormatError(f"the {encoding} message definition of {name} in the bag cannot be parsed: "
                                 f"{_one_line(exc)}") from None
    merged = dict(jazzy.fielddefs)
    merged.update(types)
    store = get_typestore(Stores.EMPTY)
    try:
        store.register(merged)
    except Exception as exc:  # inconsistent definitions
        raise BagFormatError(f"the bag's message definitions are inconsistent: {exc}") from None
    if len(_TYPESTORE_CACHE) > 32:
        _TYPESTORE_CACHE.clear()
    _TYPESTORE_CACHE[key] = store
    return store


def _one_line(exc: BaseException, limit: int = 160) -> str:
    """A parser's error in one short line (rosbags' IDL parser dumps its whole state, sets of tokens included)."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= limit else text[: limit - 1] + "…"


# --- reading only the fields one needs ---------------------------------------------------------------------
_PRIM = {
    "bool": ("?", 1),
    "byte": ("B", 1),
    "char": ("B", 1),
    "int8": ("b", 1),
    "uint8": ("B", 1),
    "int16": ("h", 2),
    "uint16": ("H", 2),
    "int32": ("i", 4),
    "uint32": ("I", 4),
    "int64": ("q", 8),
    "uint64": ("Q", 8),
    "float32": ("f", 4),
    "float64": ("d", 8),
}
_TIME = "builtin_interfaces/msg/Time"


class _Unsupported(Exception):
    """A path the field reader generator does not handle (the caller falls back to full decoding)."""


def compile_field_reader(store: Typestore, type_name: str, paths: list[tuple[str | int, ...]]):
    """A function ``raw CDR bytes -> tuple of values`` that reads only ``paths`` of ``type_name``.

    Full deserialisation builds every field of every message (numpy arrays, nested objects); for the
    dataset we need a handful of numbers per message, so this generates (like rosbags does for whole
    messages) straight-line code that walks the CDR layout, skips what is not needed with pointer
    arithmetic and unpacks only the wanted primitives. A path may end at a primitive, a string, or a
    ``builtin_interfaces/Time`` (returned as int ns); indices are allowed into arrays/sequences of
    primitives. Returns None for anything else, so callers fall back to rosbags. Malformed data raises
    ``struct.error`` or ``IndexError``.
    """
    t = normalize_type(type_name)
    try:
        fns = {end: _gen_reader(store, t, paths, end) for end in ("<", ">")}
    except (_Unsupported, KeyError):
        return None
    le, be = fns["<"], fns[">"]

    def read(data: bytes | memoryview) -> tuple:
        if len(data) < 4 or data[0] != 0 or data[1] > 1:
            raise ValueError("unsupported CDR encapsulation")
        return le(data) if data[1] else be(data)

    return read


def _gen_reader(store: Typestore, root: str, paths: list[tuple[str | int, ...]], end: str):
    """Generate the reader; ``known`` tracks the alignment of ``pos + pending`` at generation time, so
    redundant alignment is dropped and constant skips are merged into one addition."""
    lines = ["def read(buf):", "    pos = 0"]
    structs: dict[str, struct.Struct] = {}
    state = {"known": 8, "pending": 0}

    def st(code: str) -> str:
        name = "S_" + "".join(c if c.isalnum() else f"_{ord(c)}_" for c in code)
        structs[name] = struct.Struct(end + code)
        return name

    u32 = st("I")

    def need_tree(prefix: tuple) -> dict:
        """{field name: [(rest of path, output slot)]} for the paths under ``prefix``."""
        tree: dict[str, list] = {}
        for slot, p in enumerate(paths):
            if p[: len(prefix)] == prefix and len(p) > len(prefix):
                step = p[len(prefix)]
                if not isinstance(step, str):
                    raise _Unsupported("index into a struct")
                tree.setdefault(step, []).append((p[len(prefix) + 1 :], slot))
        return tree

    def emit(s: str, ind: int) -> None:
        lines.append("    " * ind + s)

    def flush(ind: int) -> None:
        if state["pending"]:
            emit(f"pos += {state['pending']}", ind)
            state["pending"] = 0

    def at() -> str:
        """Expression of the current read offset in ``buf`` (4 = after the encapsulation header)."""
        return f"pos + {4 + state['pending']}"

    def align(n: int, ind: int) -> None:
        if n <= 1 or state["known"] >= n:
            return
        flush(ind)
        emit(f"pos = (pos + {n - 1}) & -{n}", ind)
        state["known"] = n

    def walk_struct(type_: str, prefix: tuple, ind: int, stop_early: bool) -> None:
        fields = store.fielddefs[type_][1]
        tree = need_tree(prefix)
        last_needed = max((i for i, (n, _d) in enumerate(fields) if n in tree), default=-1)
        for i, (fname, desc) in enumerate(fields):
            if stop_early and i > last_needed:
                return
            walk_field(desc, tree.get(fname, []), prefix + (fname,), ind)

    def walk_field(desc: tuple, wanted: list, prefix: tuple, ind: int) -> None:
        kind = desc[0].name
        whole = [slot for rest, slot in wanted if not rest]
        if kind == "BASE":
            tname = desc[1][0]
            if any(rest for rest, _s in wanted):
                raise _Unsupported("path continues below a primitive")
            if tname == "string":
                align(4, ind)
                flush(ind)
                emit(f"n = {u32}.unpack_from(buf, pos + 4)[0]", ind)
                for slot in whole:
                    emit(f"v{slot} = bytes(buf[pos + 8:pos + 7 + n]).decode()", ind)
                emit("pos += 4 + n", ind)
                state["known"] = 1
                return
            if tname not in _PRIM:
                raise _Unsupported(tname)
            code, size = _PRIM[tname]
            align(size, ind)
            for slot in whole:
                emit(f"v{slot} = {st(code)}.unpack_from(buf, {at()})[0]", ind)
            state["pending"] += size
            state["known"] = size  # aligned to size before, a multiple of size after
            return
        if kind == "NAME":
            sub = desc[1]
            if whole:
                if sub != _TIME:
                    raise _Unsupported("a whole message as value")
                align(4, ind)
                for slot in whole:
                    emit(f"_s, _n = {st('iI')}.unpack_from(buf, {at()})", ind)
                    emit(f"v{slot} = _s * 1000000000 + _n", ind)
            walk_struct(sub, prefix, ind, stop_early=False)
            return
        if kind in ("ARRAY", "SEQUENCE"):
            sub, count = desc[1]
            if whole:
                raise _Unsupported("a whole array as value")
            idx = []
            for rest, slot in wanted:
                if not isinstance(rest[0], int) or len(rest) != 1:
                    raise _Unsupported("a path into array elements")
                idx.append((rest[0], slot))
            prim = sub[0].name == "BASE" and sub[1][0] in _PRIM
            if not prim and idx:
                raise _Unsupported("index into an array of strings or messages")
            if kind == "SEQUENCE":
                align(4, ind)
                flush(ind)
                emit(f"cnt = {u32}.unpack_from(buf, pos + 4)[0]", ind)
                emit("pos += 4", ind)
                state["known"] = 4
            elif prim:
                code, size = _PRIM[sub[1][0]]
                align(size, ind)
                for i, slot in idx:
                    if not -count <= i < count:
                        raise _Unsupported("index out of range for a fixed array")
                    emit(f"v{slot} = {st(code)}.unpack_from(buf, {at()} + {(i % count) * size})[0]", ind)
                state["pending"] += count * size
                state["known"] = min(state["known"], size)
                return
            else:
                flush(ind)
                emit(f"cnt = {count}", ind)
            if prim:
                code, size = _PRIM[sub[1][0]]
                if size > 4:  # elements are aligned only if there are any
                    emit("if cnt:", ind)
                    emit(f"    pos = (pos + {size - 1}) & -{size}", ind)
                nonneg = [i for i, _s in idx if i >= 0]
                if nonneg:
                    emit(f"if cnt <= {max(nonneg)}:", ind)
                    emit(f"    raise IndexError('index {max(nonneg)} out of range for a sequence of ' + str(cnt))", ind)
                for i, slot in idx:
                    if i >= 0:
                        emit(f"v{slot} = {st(code)}.unpack_from(buf, pos + {4 + i * size})[0]", ind)
                    else:
                        emit(f"if cnt < {-i}:", ind)
                        emit(f"    raise IndexError('index {i} out of range for a sequence of ' + str(cnt))", ind)
                        emit(f"v{slot} = {st(code)}.unpack_from(buf, pos + 4 + (cnt - {-i}) * {size})[0]", ind)
                emit(f"pos += cnt * {size}", ind)
                state["known"] = min(4, size)
                return
            emit("for _ in range(cnt):", ind)
            emit("    pass", ind)
            state["known"] = 1  # unknown inside and after the loop
            walk_field(sub, [], prefix + ("*",), ind + 1)
            flush(ind + 1)
            state["known"] = 1
            return
        raise _Unsupported(kind)

    walk_struct(root, (), 1, stop_early=True)
    lines.append("    return (" + "".join(f"v{i}, " for i in range(len(paths))) + ")")
    env: dict[str, Any] = dict(structs)
    exec(compile("\n".join(lines), f"<lfo field reader {root}>", "exec"), env)  # noqa: S102 - generated above
    return env["read"]
