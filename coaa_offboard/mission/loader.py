"""Load mission files (YAML, or QGroundControl ``.plan``) into a validated :class:`Mission`.

Every failure raises :class:`coaa_offboard.errors.MissionError` with one line per problem::

    missions/bad.yaml:14: waypoints[2].north_m: expected a valid number, got 'abc'

naming the file, the line when known, the field path and what was expected.
"""

from __future__ import annotations

import difflib
import json
import os
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError
from pydantic_core import ErrorDetails

from coaa_offboard.errors import MissionError
from coaa_offboard.mission import schema
from coaa_offboard.mission.schema import MISSION_FORMAT_VERSION, Mission

Loc = tuple[str | int, ...]
FieldAlias = Callable[[str], str]

YAML_SUFFIXES = (".yaml", ".yml")
PLAN_SUFFIXES = (".plan",)

# Tags of pydantic discriminated unions; they appear in error locations but not in files.
_UNION_TAGS = frozenset(("local_ned", "geodetic", *schema.WORLD_TYPES, *schema.FENCE_TAGS))


def _all_field_names() -> frozenset[str]:
    names: set[str] = set()
    for obj in vars(schema).values():
        if isinstance(obj, type) and issubclass(obj, BaseModel) and obj is not BaseModel:
            names.update(obj.model_fields)
    return frozenset(names)


_FIELD_NAMES = _all_field_names()


# --- YAML with line numbers -------------------------------------------------------------


class _Loader(yaml.SafeLoader):
    """SafeLoader that rejects duplicate keys and reads YAML 1.2 floats such as ``1e3``."""

    def construct_mapping(self, node: yaml.Node, deep: bool = False) -> dict[Any, Any]:
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, yaml.Node] = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        "while reading a mapping",
                        node.start_mark,
                        f"duplicate key {key!r} (first at line {seen[key].start_mark.line + 1})",
                        key_node.start_mark,
                    )
                seen[key] = key_node
        return super().construct_mapping(node, deep=deep)  # type: ignore[arg-type]


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def _parse_yaml(text: str, source: str) -> tuple[Any, yaml.Node | None]:
    """The document and its node tree (for line numbers)."""
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        data = None if node is None else loader.construct_document(node)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"{source}:{mark.line + 1}:{mark.column + 1}" if mark else source
        detail = " ".join(str(p) for p in (exc.context, exc.problem) if p)
        raise MissionError(f"{where}: YAML syntax error: {detail}") from None
    except yaml.YAMLError as exc:
        raise MissionError(f"{source}: YAML syntax error: {exc}") from None
    finally:
        loader.dispose()
    return data, node


def _line_of(node: yaml.Node | None, loc: Loc) -> int | None:
    """1-based line of the deepest node of ``loc`` present in the tree."""
    if node is None:
        return None
    line = node.start_mark.line + 1
    for part in loc:
        child: yaml.Node | None = None
        if isinstance(node, yaml.MappingNode) and isinstance(part, str):
            for key_node, value_node in node.value:
                if isinstance(key_node, yaml.ScalarNode) and key_node.value == part:
                    child = value_node
                    break
        elif (
            isinstance(node, yaml.SequenceNode)
            and isinstance(part, int)
            and 0 <= part < len(node.value)
        ):
            child = node.value[part]
        if child is None:
            break
        node = child
        line = node.start_mark.line + 1
    return line


# --- turning ValidationError into a MissionError ----------------------------------------


def field_path(loc: Loc) -> str:
    """``('waypoints', 2, 'north_m')`` -> ``'waypoints[2].north_m'``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else part
    return out


def parse_field_path(path: str) -> Loc:
    """Inverse of :func:`field_path`."""
    loc: list[str | int] = []
    for name, index in re.findall(r"([^.\[\]]+)|\[(\d+)\]", path):
        loc.append(int(index) if index else name)
    return tuple(loc)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _describe(err: ErrorDetails) -> tuple[Loc, str]:
    """Field location (without union tags) and an 'expected ...' message."""
    loc: Loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and p in _UNION_TAGS))
    kind = err["type"]
    ctx: Mapping[str, Any] = err.get("ctx") or {}
    value = err.get("input")
    scalar = not isinstance(value, dict | list)
    if kind == "mission_rule":
        return loc + parse_field_path(str(ctx["field"])), str(ctx["message"])
    if kind == "missing":
        return loc, "required field is missing"
    if kind == "extra_forbidden":
        name = str(loc[-1]) if loc else ""
        close = difflib.get_close_matches(name, sorted(_FIELD_NAMES), n=1, cutoff=0.7)
        hint = f"; did you mean {close[0]!r}?" if close else " (see docs/missions.md)"
        return loc, f"unknown field, expected none here{hint}"
    if kind == "union_tag_invalid":
        return (*loc, "type"), f"expected one of {ctx['expected_tags']}, got {ctx['tag']!r}"
    if kind == "union_tag_not_found":
        tags = ", ".join(repr(t) for t in schema.WORLD_TYPES)
        return (*loc, "type"), f"required field is missing (expected one of {tags})"
    if kind == "too_short":
        return loc, (f"expected at least {ctx['min_length']} item(s), got {ctx['actual_length']}")
    msg = err["msg"]
    msg = re.sub(r"^Input should be ", "expected ", msg)
    msg = re.sub(r"^Value error, ", "", msg)
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        msg = "expected a mapping of fields"
    if kind == "list_type":
        msg = "expected a list"
    if scalar or kind in ("model_type", "dict_type", "list_type"):
        msg += f", got {_short(value)}"
    return loc, msg


def format_validation_error(
    err: ValidationError,
    source: str,
    node: yaml.Node | None = None,
    alias: FieldAlias | None = None,
) -> str:
    """One line per problem: ``source[:line]: field: expectation``."""
    lines = []
    for detail in err.errors():
        loc, message = _describe(detail)
        name = field_path(loc) or "(top level)"
        if alias is not None:
            name = alias(name)
        line = _line_of(node, loc)
        where = f"{source}:{line}" if line is not None else source
        lines.append(f"{where}: {name}: {message}")
    return "\n".join(lines)


def validate_mission(
    data: Any,
    source: str,
    base_dir: Path | None = None,
    node: yaml.Node | None = None,
    alias: FieldAlias | None = None,
) -> Mission:
    """Validate a parsed mission mapping; relative paths resolve against ``base_dir``."""
    where = f"{source}:{_line_of(node, ())}" if node is not None else source
    if not isinstance(data, dict):
        kind = "an empty file" if data is None else type(data).__name__
        raise MissionError(
            f"{where}: (top level): expected a mapping of mission fields, got {kind}"
        )
    if "version" not in data:
        raise MissionError(
            f"{where}: version: required field is missing "
            f"(expected {MISSION_FORMAT_VERSION}, the mission format this program reads)"
        )
    version = data["version"]
    if version != MISSION_FORMAT_VERSION or isinstance(version, bool):
        line = _line_of(node, ("version",))
        at = f"{source}:{line}" if line is not None else source
        raise MissionError(
            f"{at}: version: expected {MISSION_FORMAT_VERSION} (the mission format this "
            f"program reads), got {_short(version)}"
        )
    context = {"base_dir": base_dir} if base_dir is not None else None
    try:
        return Mission.model_validate(data, context=context)
    except ValidationError as exc:
        raise MissionError(format_validation_error(exc, source, node, alias)) from None


def parse_mission_yaml(
    text: str, source: str = "<string>", base_dir: Path | None = None
) -> Mission:
    """Parse and validate mission YAML text; ``source`` names it in errors."""
    data, node = _parse_yaml(text, source)
    return validate_mission(data, source, base_dir, node)


def _read_text(path: Path, source: str) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionError(f"{source}: cannot read mission file: no such file") from None
    except IsADirectoryError:
        raise MissionError(f"{source}: cannot read mission file: it is a directory") from None
    except UnicodeDecodeError as exc:
        raise MissionError(
            f"{source}: expected UTF-8 text, {exc.reason} at byte {exc.start}"
        ) from None
    except OSError as exc:
        raise MissionError(f"{source}: cannot read mission file: {exc.strerror}") from None


def load_mission(path: str | os.PathLike[str]) -> Mission:
    """Load and validate a mission from ``.yaml``/``.yml`` or a QGroundControl ``.plan``.

    Relative paths inside the file (``prior_map``, ``sim.world.yaml``, a MovingAI ``map``
    with a directory) are resolved against the file's folder. Files they name are not
    required to exist yet.

    Raises
    ------
    MissionError
        The file cannot be read or parsed, or fails validation; the message names the file,
        the field and what was expected.
    """
    p = Path(path)
    source = str(path)
    suffix = p.suffix.lower()
    if suffix not in YAML_SUFFIXES + PLAN_SUFFIXES:
        raise MissionError(
            f"{source}: expected a mission file ending in .yaml, .yml or .plan, got {p.suffix!r}"
        )
    text = _read_text(p, source)
    base_dir = p.resolve().parent
    if suffix in PLAN_SUFFIXES:
        from coaa_offboard.mission.qgc_plan import parse_plan

        return parse_plan(text, source, base_dir)
    return parse_mission_yaml(text, source, base_dir)


def load_plan_json(text: str, source: str) -> Any:
    """Parse ``.plan`` JSON, with the line/column of syntax errors."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionError(
            f"{source}:{exc.lineno}:{exc.colno}: JSON syntax error: {exc.msg}"
        ) from None


def mission_to_yaml(mission: Mission, header: str | None = None) -> str:
    """YAML text of a mission, defaults left out; ``header`` becomes a leading comment."""
    data = mission.model_dump(mode="json", exclude_defaults=True)
    data = {"version": mission.version, **data}
    text = yaml.safe_dump(data, sort_keys=False, allow_unicode=True, default_flow_style=None)
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + text
    return text
