"""The one strict loader of every configuration dataclass, and the YAML files shipped with the package.

`load_config(Schema, path)` reads YAML with pydrake's `yaml_load_typed` over
`Schema()`: keys that are not fields are errors naming them, missing keys keep
the dataclass defaults, and a schema's `validate()` (when it has one) runs on
the result. Every failure is a `ConfigError` whose message starts with the
file. Modules whose dataclasses are loaded here must not use
`from __future__ import annotations`: `yaml_load_typed` reads the field types
at run time (tests/test_configs.py checks every schema and shipped file).
"""

from importlib import resources
from pathlib import Path

import yaml

PACKAGE = "synteleop.config"


class ConfigError(ValueError):
    """A configuration that cannot be used; the message names the file and the key or value at fault."""


def packaged(name: str) -> Path:
    """Path of a YAML file shipped in synteleop/config (e.g. "retarget_vector.yaml")."""
    path = Path(str(resources.files(PACKAGE).joinpath(name)))
    if not path.is_file():
        shipped = sorted(p.name for p in path.parent.glob("*.yaml"))
        raise ConfigError(f"no packaged config {name!r}; shipped: {shipped}")
    return path


def load_config(
    schema: type,
    path: str | Path | None = None,
    *,
    child_name: str | None = None,
    text: str | None = None,
    defaults=None,
):
    """An instance of the dataclass `schema` from the YAML file `path` (or YAML `text`); defaults when both are None.

    `text` with `path` reads the text and names the file in messages. `defaults` (an instance of `schema`) is what
    the YAML is merged into instead of `schema()`: mappings key by key, lists and scalars replaced.
    """
    defaults = schema() if defaults is None else defaults
    if path is None and text is None:
        return defaults
    from pydrake.common.yaml import yaml_load_typed

    where = "<text>" if path is None else str(path)
    if text is None and not Path(path).is_file():
        raise ConfigError(f"{where}: no such config file")
    source = {"data": text} if text is not None else {"filename": str(path)}
    try:
        config = yaml_load_typed(schema=schema, child_name=child_name, defaults=defaults, **source)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{where}: not valid YAML: {_one_line(exc)}") from None
    except AssertionError as exc:
        # pydrake asserts when a scalar stands where the schema wants a mapping (a nested config).
        raise ConfigError(f"{where}: {schema.__name__}: {exc!s} where a mapping was expected") from None
    except (RuntimeError, TypeError, ValueError, AttributeError) as exc:
        raise ConfigError(f"{where}: {schema.__name__}: {_one_line(exc)}") from None
    validate = getattr(config, "validate", None)
    if validate is not None:
        try:
            validate()
        except ValueError as exc:
            raise ConfigError(f"{where}: {schema.__name__}: {exc}") from None
    return config


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return " ".join(line.strip() for line in text.splitlines() if line.strip())
