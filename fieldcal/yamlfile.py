"""The one YAML loader: every YAML file fieldcal reads goes through :func:`load`.

Recipes, campaign.yaml, keyrings, report templates, site templates and import profiles are
read here. ``load(path)`` returns ``(data, lines)``: ``lines`` maps a key path such as
``("steps", 2, "points")`` to the 1-based line where that value starts, so every later error
can name ``file:line``.

How (see docs/formats.md, "YAML files"):

- libyaml (``yaml.CSafeLoader``) scans and parses when PyYAML was built with it, else the
  pure-Python ``yaml.SafeLoader``; either way only the *events* are used. The node tree is
  built here from the events, without recursion, so the checks below run before anything is
  constructed, and values are built by PyYAML's safe constructor only.
- Refused, each as one :class:`~fieldcal.errors.RecipeError` naming ``file:line:col``
  (exit 2): aliases (``*name``; an alias bomb therefore costs no more than its text), nesting
  deeper than :data:`MAX_DEPTH`, a mapping or list used as a key (``? [a, b]``), the same key
  twice in one mapping (both lines named), files over :data:`MAX_BYTES`, more than one
  document, and any tag outside YAML's safe core schema.
- The result of a file is cached per process by the SHA-256 of its bytes (a shipped recipe is
  parsed once however many procedures use it); callers get a fresh copy of the data.
"""

from __future__ import annotations

import copy
import functools
import hashlib
from pathlib import Path
from types import SimpleNamespace

from fieldcal.errors import RecipeError

_Loader = None  # PyYAML's loader class; None: libyaml's (yaml.CSafeLoader) when built with it, else yaml.SafeLoader
MAX_DEPTH = 64
MAX_BYTES = 16 * 1024 * 1024
_CACHE_MAX = 64
_cache: dict[str, tuple[object, dict]] = {}
_MERGE = "tag:yaml.org,2002:merge"


@functools.cache
def _pyyaml() -> SimpleNamespace:
    """PyYAML's pieces used here, imported with the first YAML text read or written."""
    # lazy import (start-up time): PyYAML costs about 60 ms of CPU (docs/startup-and-import.md);
    # importing this module costs nothing, so a module that reads YAML only on a rare path (an
    # import profile, a station layout, a keyring) imports it at its top all the same
    import yaml
    from yaml.constructor import SafeConstructor
    from yaml.events import (
        AliasEvent,
        DocumentStartEvent,
        MappingEndEvent,
        MappingStartEvent,
        ScalarEvent,
        SequenceEndEvent,
        SequenceStartEvent,
        StreamEndEvent,
    )
    from yaml.nodes import MappingNode, ScalarNode, SequenceNode
    from yaml.resolver import Resolver

    class Constructor(SafeConstructor):
        """PyYAML's safe constructor, fed with nodes built by :func:`_compose`."""

    class PlainDumper(yaml.SafeDumper):
        """Writes a value shared by two places twice, never as an anchor and alias (which
        :func:`load` refuses)."""

        def ignore_aliases(self, data) -> bool:
            return True

    return SimpleNamespace(
        yaml=yaml, Loader=getattr(yaml, "CSafeLoader", None) or yaml.SafeLoader,
        Constructor=Constructor, PlainDumper=PlainDumper, Resolver=Resolver,
        MappingNode=MappingNode, ScalarNode=ScalarNode, SequenceNode=SequenceNode,
        AliasEvent=AliasEvent, DocumentStartEvent=DocumentStartEvent, MappingEndEvent=MappingEndEvent,
        MappingStartEvent=MappingStartEvent, ScalarEvent=ScalarEvent, SequenceEndEvent=SequenceEndEvent,
        SequenceStartEvent=SequenceStartEvent, StreamEndEvent=StreamEndEvent)


def _where(name: str, mark) -> str:
    return f"{name}:{mark.line + 1}:{mark.column + 1}" if mark is not None else name


def _fail(msg: str, name: str, mark) -> RecipeError:
    return RecipeError(f"not valid YAML: {msg}", context=_where(name, mark))


def _key_value(node, constructor, name: str):
    """The Python value of a scalar key node (a key must be hashable)."""
    try:
        key = constructor.construct_object(node)
        hash(key)
    except TypeError:
        raise _fail("a key must be a plain value", name, node.start_mark) from None
    return key


def _compose(events, name: str):
    """The single document's root node from the event stream, checking as it goes.

    Returns ``(node, lines)`` or ``(None, {})`` for an empty document.
    """
    y = _pyyaml()
    ScalarNode, SequenceNode, MappingNode = y.ScalarNode, y.SequenceNode, y.MappingNode
    resolver = y.Resolver()
    constructor = y.Constructor()
    lines: dict[tuple, int] = {}
    # stack entries: [node, path, pending_key_or_None, seen_keys, next_index]
    stack: list[list] = []
    root = None
    documents = 0

    def attach(node, mark):
        nonlocal root
        if not stack:
            root = node
            lines[()] = mark.line + 1
            return ()
        top = stack[-1]
        parent, path = top[0], top[1]
        if isinstance(parent, SequenceNode):
            index = top[4]
            top[4] += 1
            parent.value.append(node)
            p = path + (index,)
            lines[p] = mark.line + 1
            return p
        if top[2] is None:  # this node is a key
            if not isinstance(node, ScalarNode):
                raise _fail("a mapping or list cannot be a key", name, mark)
            if node.tag == _MERGE:
                raise _fail("merge keys (<<) are not allowed: write the keys out", name, mark)
            key = _key_value(node, constructor, name)
            seen = top[3]
            if key in seen:
                raise _fail(f"duplicate key {key!r} (first at line {seen[key]}, again at line "
                            f"{mark.line + 1})", name, mark)
            seen[key] = mark.line + 1
            top[2] = (node, key)
            lines[path + (key,)] = mark.line + 1
            return None
        key_node, key = top[2]
        top[2] = None
        parent.value.append((key_node, node))
        return path + (key,)

    for event in events:
        if isinstance(event, y.ScalarEvent):
            tag = event.tag
            if tag is None or tag == "!":
                tag = resolver.resolve(ScalarNode, event.value, event.implicit)
            attach(ScalarNode(tag, event.value, event.start_mark, event.end_mark, style=event.style),
                   event.start_mark)
        elif isinstance(event, (y.SequenceStartEvent, y.MappingStartEvent)):
            if len(stack) >= MAX_DEPTH:
                raise _fail(f"nested deeper than {MAX_DEPTH} levels", name, event.start_mark)
            seq = isinstance(event, y.SequenceStartEvent)
            tag = event.tag
            if tag is None or tag == "!":
                tag = resolver.resolve(SequenceNode if seq else MappingNode, None, event.implicit)
            node = (SequenceNode if seq else MappingNode)(tag, [], event.start_mark, None,
                                                         flow_style=event.flow_style)
            path = attach(node, event.start_mark)
            if path is None:  # attach refused it as a key already; unreachable
                raise _fail("a mapping or list cannot be a key", name, event.start_mark)
            stack.append([node, path, None, {}, 0])
        elif isinstance(event, (y.SequenceEndEvent, y.MappingEndEvent)):
            node = stack.pop()[0]
            node.end_mark = event.end_mark
        elif isinstance(event, y.AliasEvent):
            raise _fail(f"aliases (*{event.anchor}) are not allowed: write the value out",
                        name, event.start_mark)
        elif isinstance(event, y.DocumentStartEvent):
            documents += 1
            if documents > 1:
                raise _fail("more than one document ('---') in the file", name, event.start_mark)
        elif isinstance(event, y.StreamEndEvent):
            break
    return root, lines


def load_text(text: str, name: str):
    """Parse YAML text; returns ``(data, lines)``. Every refusal names ``name:line:col``."""
    y = _pyyaml()
    loader = None
    try:
        loader = (_Loader or y.Loader)(text)

        def events():
            while loader.check_event():
                yield loader.get_event()
        node, lines = _compose(events(), name)
        if node is None:
            return None, {}
        data = y.Constructor().construct_document(node)
    except y.yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        raise RecipeError(f"not valid YAML: {exc.problem or exc.context}",
                          context=_where(name, mark)) from None
    except y.yaml.reader.ReaderError as exc:
        line = text.count("\n", 0, exc.position) + 1
        raise RecipeError(f"not valid YAML: character #x{exc.character:04x} is not allowed",
                          context=f"{name}:{line}") from None
    except y.yaml.YAMLError as exc:
        raise RecipeError(f"not valid YAML: {' '.join(str(exc).split())}", context=name) from None
    except RecursionError:  # not reachable within MAX_DEPTH; kept so nothing escapes as a crash
        raise RecipeError("not valid YAML: nested too deeply", context=name) from None
    finally:
        if loader is not None:
            loader.dispose()
    return data, lines


def load_bytes(raw: bytes, name: str):
    """``(data, lines, sha256)`` of YAML bytes (UTF-8, BOM allowed); cached by SHA-256."""
    if len(raw) > MAX_BYTES:
        raise RecipeError(f"file is too large for a YAML file ({len(raw)} bytes, at most {MAX_BYTES})",
                          context=name)
    sha = hashlib.sha256(raw).hexdigest()
    hit = _cache.get(sha)
    if hit is None:
        try:
            text = raw.decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            raise RecipeError(f"not UTF-8 text (byte {exc.start})", context=name) from None
        if "\x00" in text:
            raise RecipeError("not valid YAML: NUL byte in the text", context=name)
        hit = load_text(text, name)
        if len(_cache) >= _CACHE_MAX:
            _cache.pop(next(iter(_cache)))
        _cache[sha] = hit
    data, lines = hit
    return copy.deepcopy(data), dict(lines), sha


def read_bytes(path) -> bytes:
    """The bytes of a YAML file; errors name the file."""
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise RecipeError("file not found", context=str(path)) from None
    except IsADirectoryError:
        raise RecipeError("is a directory, not a YAML file", context=str(path)) from None
    except OSError as exc:
        raise RecipeError(f"cannot read: {exc.strerror}", context=str(path)) from None


def load_with_sha(path):
    """``(data, lines, sha256)`` of a YAML file; errors name the file."""
    return load_bytes(read_bytes(path), str(path))


def load(path) -> tuple[object, dict]:
    """``(data, lines)`` of a YAML file (see the module docstring)."""
    data, lines, _ = load_with_sha(path)
    return data, lines


def dump(data, **options) -> str:
    """YAML text of ``data`` that :func:`load` reads back: safe types only, no aliases."""
    y = _pyyaml()
    return y.yaml.dump(data, Dumper=y.PlainDumper, **options)


def line_of(lines: dict, loc) -> int | None:
    """The line of the deepest known prefix of loc (pydantic error locations included)."""
    loc = tuple(loc)
    while loc:
        if loc in lines:
            return lines[loc]
        loc = loc[:-1]
    return lines.get(())


def pydantic_error(exc, name: str, lines: dict, what: str = "") -> RecipeError:
    """Turn a pydantic ValidationError into one RecipeError naming file:line and the key."""
    errs = exc.errors()
    first = errs[0]
    loc = tuple(x for x in first["loc"] if not (isinstance(x, str) and x.startswith("function-")))
    line = line_of(lines, loc)
    where = f"{name}:{line}" if line else name
    key = ".".join(str(x) for x in loc) or "(top level)"
    msg = first["msg"]
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    more = f" (and {len(errs) - 1} more problem(s))" if len(errs) > 1 else ""
    return RecipeError(f"{what}{key}: {msg}{more}", context=where)
