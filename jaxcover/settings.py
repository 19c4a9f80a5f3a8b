"""Settings read from text, with one-line errors: YAML that refuses a key given twice,
dotted ``--set`` overrides, and the ``NAME=VALUE,...`` lists of the command line."""

from __future__ import annotations

from typing import Any

import yaml


class ConfigError(ValueError):
    """A config that cannot be read or built; the message names the key or the file."""


class _DuplicateKey(yaml.constructor.ConstructorError):
    pass


class _StrictLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses a key given twice in one mapping (SafeLoader keeps the last
    value without a word)."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            lines: dict[Any, int] = {}  # key -> the line it first appears on
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":  # '<<: *anchor' may repeat keys
                    continue
                key = self.construct_object(key_node, deep=True)
                line = key_node.start_mark.line + 1
                try:
                    first = lines.get(key)
                except TypeError:  # an unhashable key: SafeLoader's own error names it
                    break
                if first is not None:
                    raise _DuplicateKey(
                        None, None, f"duplicate key {key!r} (lines {first} and {line})"
                    )
                lines[key] = line
        return super().construct_mapping(node, deep=deep)


def _yaml_load(stream):
    """YAML as yaml.safe_load reads it, but a duplicated mapping key is an error."""
    return yaml.load(stream, Loader=_StrictLoader)  # a SafeLoader subclass


def _yaml_problem(e: yaml.YAMLError) -> str:
    """A YAML error on one line (PyYAML's own message spans several, with a caret)."""
    if not isinstance(e, yaml.MarkedYAMLError):
        return " ".join(str(e).split())
    where = lambda mark: f"line {mark.line + 1}, column {mark.column + 1}"
    text = e.problem or e.context or type(e).__name__
    if e.problem_mark is not None:
        text += f" at {where(e.problem_mark)}"
    if e.problem and e.context:
        text += f" ({e.context}" + (f" at {where(e.context_mark)})" if e.context_mark else ")")
    return " ".join(text.split())


def parse_yaml(text: str, what: str, invalid: str, sep: str = ": "):
    """``text`` as YAML, or a one-line ConfigError naming ``what`` (a duplicated key, or
    ``what + sep + invalid`` and the parser's problem)."""
    try:
        return _yaml_load(text)
    except _DuplicateKey as e:
        raise ConfigError(f"{what}: {_yaml_problem(e)}") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{what}{sep}{invalid}: {_yaml_problem(e)}") from None


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``a.b=value`` overrides (values parsed as YAML) to a nested dict."""
    data = dict(data)
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key=value")
        key, raw = item.split("=", 1)
        value = parse_yaml(raw, f"override {item!r}", "the value is not valid YAML")
        node = data
        parts = key.strip().split(".")
        for i, p in enumerate(parts[:-1]):
            sub = node.get(p)
            if sub is not None and not isinstance(sub, dict):
                section = ".".join(parts[: i + 1])
                raise ConfigError(
                    f"override {item!r}: {section!r} is a value ({sub!r}), not a config section"
                )
            node[p] = dict(sub or {})
            node = node[p]
        node[parts[-1]] = value
    return data


def parse_settings(spec: str, kinds: dict[str, type], what: str) -> dict[str, Any]:
    """``"a=1, b=2"`` -> ``{"a": kinds["a"]("1"), "b": ...}``: the ``NAME=VALUE,...`` lists of
    the command line (``eval.py --noise``, ``--controller``). An unknown name, a missing value,
    a name given twice and an unreadable value raise ValueError naming ``what`` and the item."""
    out: dict[str, Any] = {}
    for item in filter(None, (s.strip() for s in spec.split(","))):
        name, eq, value = (s.strip() for s in item.partition("="))
        if name not in kinds:
            raise ValueError(f"unknown {what} setting {name!r}: expected one of {sorted(kinds)}")
        if name in out:
            raise ValueError(f"{what} setting {name} given twice in {spec!r}")
        try:
            if not eq:
                raise ValueError
            out[name] = kinds[name](value)
        except ValueError:
            kind = {int: "an int", float: "a float"}.get(kinds[name], "a")
            raise ValueError(
                f"{what} setting {name} needs {kind} value (name=value), got {item!r}"
            ) from None
    return out
