"""Reading scenario YAML, bounded and strict: a parse that refuses what would cost more
than a scenario may (a file over 1 MiB, more than 100 000 nodes with its aliases
expanded, nesting too deep), reads YAML 1.2 floats and refuses duplicate keys; and Drake's
`yaml_load_typed` into dataclasses, whose refusals `locate` turns into one line naming
the field. Every error is a `ScenarioError`.
"""

import dataclasses
import re
import typing
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_dump, yaml_load_typed

MAX_SCENARIO_BYTES = 1 << 20  # 1 MiB: a scenario file, or a text given to load_scenario
MAX_YAML_NODES = 100_000  # nodes with YAML aliases expanded: refuses an alias bomb cheaply


class ScenarioError(ValueError):
    """A scenario that cannot run; the message is one line naming the field."""


def short(value, limit: int = 80) -> str:
    """repr(value), cut to `limit` characters (for one-line errors)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _kind(tp) -> str:
    """What a value of schema type `tp` must be, in words."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is list:
        return "a list of mappings" if dataclasses.is_dataclass(args[0]) else \
            f"a list of {_kind(args[0]).split(' ', 1)[1]}s"
    if args and type(None) in args:
        return _kind(next(a for a in args if a is not type(None))) + " or null"
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false"}.get(
        tp, "a mapping")


def load_typed(schema, data: dict):
    """`data` loaded into the dataclass `schema` by Drake (strict: unknown keys refused)."""
    return yaml_load_typed(schema=schema, data=yaml_dump(data))


def _hints(schema) -> dict:
    try:
        return typing.get_type_hints(schema)
    except (NameError, TypeError):
        return {f.name: f.type for f in dataclasses.fields(schema)}


def check_types(schema, data, where: str = "") -> None:
    """Refuse, in one line naming the field, a value whose YAML type is not the schema's:
    what Drake's loader would coerce (`modules: '2'`, `2.0`, `end_effector: "false"`) or
    fail an assertion on (`goal: null`, a list for a mapping). Unknown keys are left to
    `locate`."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{where or 'a scenario'} must be a mapping (got {short(data)})")
    types = _hints(schema)
    for key, value in data.items():
        if key in types:
            _check_value(types[key], value, f"{where}.{key}" if where else str(key))


def _check_value(tp, value, label: str) -> None:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if args and type(None) in args and origin is not list:  # Optional
        if value is None:
            return
        tp = next(a for a in args if a is not type(None))
        origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise ScenarioError(f"{label} must be {_kind(tp)} (got {short(value)})")
        for k, v in enumerate(value):
            name = v.get("name") if isinstance(v, dict) else None
            sub = f"{label}.{name}" if isinstance(name, str) and name else f"{label}[{k}]"
            _check_value(args[0], v, sub)
        return
    if dataclasses.is_dataclass(tp):
        check_types(tp, value, label)
        return
    ok = {bool: lambda v: isinstance(v, bool),
          int: lambda v: isinstance(v, int) and not isinstance(v, bool),
          float: lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
          str: lambda v: isinstance(v, str)}.get(tp)
    if ok is not None and not ok(value):
        raise ScenarioError(f"{label} must be {_kind(tp)} (got {short(value)})")


def locate(schema, data, where: str) -> str:
    """The one-line message naming the field of `data` that Drake's loader refuses."""
    if not isinstance(data, dict):
        return f"{where or 'a scenario'} must be a mapping (got {short(data)})"
    types = {f.name: f.type for f in dataclasses.fields(schema)}
    for key, value in data.items():
        label = f"{where}.{key}" if where else str(key)
        if key not in types:
            return f"unknown field {label!r} (allowed: {', '.join(types)})"
        try:
            load_typed(schema, {key: value})
            continue
        except (RuntimeError, ValueError, TypeError, AttributeError):
            pass
        tp = types[key]
        inner = next((a for a in typing.get_args(tp) if a is not type(None)), tp) \
            if typing.get_origin(tp) is not list else tp
        if dataclasses.is_dataclass(inner) and isinstance(value, dict):
            return locate(inner, value, label)
        item = typing.get_args(tp)[0] if typing.get_origin(tp) is list else None
        if item is not None and dataclasses.is_dataclass(item) and isinstance(value, list):
            for k, v in enumerate(value):
                name = v.get("name") if isinstance(v, dict) else None
                sub = f"{label}.{name}" if isinstance(name, str) and name else f"{label}[{k}]"
                try:
                    load_typed(item, v if isinstance(v, dict) else {"": v})
                except (RuntimeError, ValueError, TypeError, AttributeError):
                    return locate(item, v, sub)
        return f"{label} must be {_kind(tp)} (got {short(value)})"
    return f"{where or 'scenario'}: not loadable"


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2 floats (`5e-2`, `1e308`: YAML 1.1 reads them as
    text) and duplicate keys refused (YAML 1.1 keeps the last one silently)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if isinstance(key, typing.Hashable) and key in seen:
                raise ScenarioError(f"the key {short(key)} appears twice in one mapping "
                                    f"(line {key_node.start_mark.line + 1})")
            seen.add(key)
        return super().construct_mapping(node, deep)


_FLOAT_12 = re.compile(r"""^(?:[-+]?(?:[0-9]+\.[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?
                             |[-+]?[0-9]+[eE][-+]?[0-9]+
                             |[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$""", re.X)
# YAML 1.2's core schema for integers and booleans too: decimal integers only (no 0x2,
# 0o7, 1_000 or 1:30) and true/false only (no yes, no, on, off), so nothing is coerced
_INT_12 = re.compile(r"^[-+]?(?:0|[1-9][0-9]*)$")
_BOOL_12 = re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$")
_RESOLVERS_12 = {"tag:yaml.org,2002:float": _FLOAT_12, "tag:yaml.org,2002:int": _INT_12,
                 "tag:yaml.org,2002:bool": _BOOL_12}
_Loader.yaml_implicit_resolvers = {
    first: [(tag, _RESOLVERS_12.get(tag, regexp)) for tag, regexp in resolvers]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}
for _first in "0123456789-+.":
    if not any(tag == "tag:yaml.org,2002:float"
               for tag, _ in _Loader.yaml_implicit_resolvers.get(_first, [])):
        _Loader.yaml_implicit_resolvers.setdefault(_first, []).insert(
            0, ("tag:yaml.org,2002:float", _FLOAT_12))


def _expanded_size(node, limit: int) -> int:
    """Nodes of `node` with every alias expanded (what constructing and re-dumping it
    costs), counted without expanding anything; stops counting past `limit`."""
    memo, stack, order = {}, [node], []
    while stack:  # post-order without recursion: a deep document cannot overflow it
        n = stack.pop()
        if id(n) in memo:
            continue
        memo[id(n)] = None
        order.append(n)
        if isinstance(n, yaml.SequenceNode):
            stack.extend(n.value)
        elif isinstance(n, yaml.MappingNode):
            stack.extend(x for pair in n.value for x in pair)
    for n in reversed(order):
        if isinstance(n, yaml.SequenceNode):
            children = n.value
        elif isinstance(n, yaml.MappingNode):
            children = [x for pair in n.value for x in pair]
        else:
            children = []
        memo[id(n)] = min(limit + 1, 1 + sum(memo[id(c)] or 0 for c in children))
    return memo[id(node)]


def parse_yaml_mapping(text: str) -> dict:
    """The YAML mapping of `text`, parsed within the bounds of the module constants."""
    if len(text.encode()) > MAX_SCENARIO_BYTES:
        raise ScenarioError(f"a scenario is at most {MAX_SCENARIO_BYTES} bytes (got "
                            f"{len(text.encode())})")
    loader = None
    try:
        loader = _Loader(text)
        node = loader.get_single_node()
        if node is None:
            return {}
        size = _expanded_size(node, MAX_YAML_NODES)
        if size > MAX_YAML_NODES:
            raise ScenarioError(f"a scenario holds at most {MAX_YAML_NODES} YAML nodes with "
                                f"its aliases expanded (this one more)")
        data = loader.construct_document(node)
    except ScenarioError:
        raise
    except RecursionError:
        raise ScenarioError("not valid YAML: nested too deeply") from None
    except yaml.YAMLError as e:
        raise ScenarioError(f"not valid YAML: {' '.join(str(e).split())[:200]}") from None
    finally:
        if loader is not None:
            loader.dispose()
    if not isinstance(data, dict):
        raise ScenarioError("a scenario must be a YAML mapping of fields")
    private = sorted(str(k) for k in data if isinstance(k, str) and k.startswith("_"))
    if private:
        raise ScenarioError(f"unknown field {private[0]!r} (keys starting with '_' are not "
                            f"scenario fields)")
    return data


def read_scenario_text(path: str | Path) -> str:
    """A scenario file's text: a file (not a directory) of at most MAX_SCENARIO_BYTES of
    UTF-8. The errors do not repeat the path: callers name it once."""
    path = Path(path)
    if path.is_dir():
        raise ScenarioError("is a directory, not a scenario file")
    if not path.is_file():
        raise ScenarioError("scenario file not found")
    size = path.stat().st_size
    if size > MAX_SCENARIO_BYTES:
        raise ScenarioError(f"a scenario is at most {MAX_SCENARIO_BYTES} bytes (got {size})")
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(f"not UTF-8 text (byte {e.start})") from None
    except OSError as e:
        raise ScenarioError(f"cannot be read ({e.strerror})") from None


def set_field(data: dict, dotted: str, value) -> None:
    """Set the field `dotted` (`control.period` or `control__period`) of a mapping."""
    *path, leaf = dotted.replace("__", ".").split(".")
    node = data
    for part in path:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ScenarioError(f"{'.'.join(path)} is not a mapping; cannot set {dotted}")
    node[leaf] = value
