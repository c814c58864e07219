"""Safe YAML with line numbers: every error about a recipe or a manifest names file:line.

``load(path)`` returns ``(data, lines)`` where ``lines`` maps a key path such as
``("steps", 2, "points")`` to the 1-based line where that value starts. Only the safe loader's
constructors are used (``yaml.SafeLoader``).
"""

from __future__ import annotations

from pathlib import Path

import yaml

from fieldcal.errors import RecipeError


class _LineLoader(yaml.SafeLoader):
    pass


def _walk(node, path, lines, loader):
    lines[path] = node.start_mark.line + 1
    if isinstance(node, yaml.MappingNode):
        for key_node, value_node in node.value:
            key = loader.construct_object(key_node, deep=True)
            lines[path + (key,)] = key_node.start_mark.line + 1
            _walk(value_node, path + (key,), lines, loader)
            lines[path + (key,)] = key_node.start_mark.line + 1
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _walk(item, path + (i,), lines, loader)


def load_text(text: str, name: str):
    """Parse YAML text; returns (data, lines). Syntax errors name name:line:col."""
    try:
        loader = _LineLoader(text)
        try:
            node = loader.get_single_node()
            if node is None:
                return None, {}
            lines: dict[tuple, int] = {}
            _walk(node, (), lines, loader)
            data = loader.construct_document(node)
        finally:
            loader.dispose()
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"{name}:{mark.line + 1}:{mark.column + 1}" if mark else name
        raise RecipeError(f"not valid YAML: {exc.problem or exc.context}", context=where) from None
    except yaml.YAMLError as exc:
        raise RecipeError(f"not valid YAML: {exc}", context=name) from None
    return data, lines


def load(path) -> tuple[object, dict]:
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise RecipeError("file not found", context=str(path)) from None
    except OSError as exc:
        raise RecipeError(f"cannot read: {exc.strerror}", context=str(path)) from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise RecipeError(f"not UTF-8 text (byte {exc.start})", context=str(path)) from None
    return load_text(text, str(path))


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
