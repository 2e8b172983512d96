"""The layers a configuration is built from: YAML files, ``--set`` strings, and nested updates applied with checks.

:mod:`rararl_jax.config` holds the frozen dataclasses and says which layers
make a run (defaults, ``configs/NAME.yaml``, a scale preset, ``--set``); this
module does the work of one layer, for any frozen dataclass whose fields are
either plain values (top-level keys such as ``name`` and ``seed``) or frozen
dataclasses (sections such as ``env`` and ``train``):

* :func:`apply_updates`: a nested mapping ``{section: {key: value}}`` applied
  to a config, every key checked (unknown sections and keys, keys a layer may
  not set, wrong types: one-line :class:`~rararl_jax.config_checks.ConfigError`);
* :func:`load_yaml` / :func:`read_yaml`: YAML, with YAML 1.2 floats (``3e-4``);
* :func:`parse_override`: ``section.key=value`` as a nested update;
* :func:`to_dict`: a config as plain nested dicts and lists, for YAML and JSON.

Imports nothing of the package but :mod:`rararl_jax.config_checks`.
"""

from __future__ import annotations

import dataclasses
import re
import typing
from typing import Any, Mapping

import yaml

from rararl_jax.config_checks import ConfigError, coerce


def field_types(cls: type) -> dict[str, Any]:
    """Each field of the dataclass ``cls`` -> its type (string annotations resolved), in field order."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def sections(cls: type) -> dict[str, type]:
    """The fields of ``cls`` that are dataclasses themselves (its sections) -> their classes, in field order."""
    return {name: tp for name, tp in field_types(cls).items() if dataclasses.is_dataclass(tp)}


def apply_updates(config: Any, updates: Mapping[str, Any], *, source: str,
                  allowed: frozenset[str] | None = None) -> Any:
    """Apply a nested mapping of updates to ``config``, validating every key.

    Args:
      config: a frozen dataclass instance (e.g. :class:`rararl_jax.config.Config`).
      updates: ``{top_key: value}`` and ``{section: {key: value}}`` entries.
      source: where the updates come from, the start of every error message
        (e.g. ``configs/scales/cpu.yaml``, ``--set train.gamma=2``).
      allowed: the only keys this layer may set (``"section.key"`` or a top key);
        None: any.

    Returns:
      A new config with the updates applied; each value coerced to its field's type.

    Raises:
      ConfigError: not a mapping, unknown section or key, a key not in ``allowed``, a wrong type.
    """
    if not isinstance(updates, Mapping):
        raise ConfigError(f"{source}: expected a mapping of sections, got {type(updates).__name__}")
    types_ = field_types(type(config))
    parts = sections(type(config))
    top_keys = tuple(k for k in types_ if k not in parts)
    top: dict[str, Any] = {}
    for section, body in updates.items():
        if section in top_keys:
            if allowed is not None and section not in allowed:
                raise ConfigError(f"{source}: key '{section}' may not be set here")
            top[section] = coerce(section, types_[section], body)
            continue
        if section not in parts:
            raise ConfigError(
                f"{source}: unknown config section '{section}'; allowed: "
                f"{', '.join(top_keys + tuple(parts))}"
            )
        if not isinstance(body, Mapping):
            raise ConfigError(f"{source}: section '{section}' must be a mapping of keys")
        keys = field_types(parts[section])
        changes = {}
        for key, value in body.items():
            full = f"{section}.{key}"
            if key not in keys:
                raise ConfigError(
                    f"{source}: unknown config key '{full}'; allowed in '{section}': "
                    f"{', '.join(keys)}"
                )
            if allowed is not None and full not in allowed:
                raise ConfigError(
                    f"{source}: key '{full}' is not a size and may not be set by a scale preset"
                )
            changes[key] = coerce(full, keys[key], value)
        top[section] = dataclasses.replace(getattr(config, section), **changes)
    return dataclasses.replace(config, **top)


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that also reads YAML 1.2 floats such as ``3e-4``.

    PyYAML follows YAML 1.1, where a float needs a dot (``3.0e-4``), so
    ``3e-4`` would load as the string ``'3e-4'``. The extra resolver is
    registered on this subclass only; ``yaml.safe_load`` elsewhere is unchanged.
    """


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def load_yaml(text: str) -> Any:
    """Parse YAML text safely, reading ``3e-4`` as a float (:class:`_Loader`)."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 (a SafeLoader subclass)


def read_yaml(path: Any) -> dict[str, Any]:
    """The mapping in the YAML file ``path`` (a ``Path`` or resource: ``.read_text()``); ``{}`` for an empty file.

    Raises:
      ConfigError: the file is not valid YAML.
    """
    try:
        data = load_yaml(path.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML ({err.__class__.__name__})") from None
    return data or {}


def parse_override(text: str) -> dict[str, Any]:
    """Turn ``section.key=value`` into a nested update; the value is parsed as YAML.

    Raises:
      ConfigError: if the text is not of that form.
    """
    if "=" not in text:
        raise ConfigError(f"--set expects section.key=value, got {text!r}")
    path, raw = text.split("=", 1)
    parts = path.strip().split(".")
    if not all(parts) or len(parts) > 2:
        raise ConfigError(f"--set expects section.key=value, got {text!r}")
    try:
        value = load_yaml(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    if len(parts) == 1:
        return {parts[0]: value}
    return {parts[0]: {parts[1]: value}}


def to_dict(config: Any) -> dict[str, Any]:
    """Plain nested dict of ``config`` (tuples as lists), for YAML/JSON."""

    def plain(obj: Any) -> Any:
        if dataclasses.is_dataclass(obj):
            return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
        if isinstance(obj, tuple):
            return [plain(v) for v in obj]
        return obj

    return plain(config)


__all__ = ["apply_updates", "field_types", "load_yaml", "parse_override", "read_yaml", "sections", "to_dict"]
