"""Checked reading of TOML tables: every error names the file and the field.

Used for plant specs (:mod:`plant_models.spec`), scenarios (:mod:`orchestrator.config.scenario`) and sweeps.
It raises :class:`TomlError`; a user of it raises its own error type instead by subclassing
:class:`TomlTable` with another ``error`` (``plant_models.SpecTable`` raises ``SpecError``).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import re
import tomllib
import types
import typing
from pathlib import Path
from typing import Any

__all__ = ["TomlTable", "TomlError", "read_toml", "check_number"]


class TomlError(ValueError):
    """A TOML file or table does not hold what is expected (the message names the file and the field)."""


#: The largest TOML file read (64 MiB: an events file of 100,000 events is about 8 MiB).
MAX_TOML_BYTES = 64 * 2**20


def read_toml(path: str | Path, error_type: type[Exception] = TomlError) -> dict[str, Any]:
    """Parse a TOML file, turning every I/O or syntax problem into a one-line `error_type`; a file that is not a
    regular one (a FIFO, a device: reading would block) or holds more than :data:`MAX_TOML_BYTES` is refused."""
    path = Path(path)
    if path.exists() and not (path.is_file() or path.is_dir()):
        raise error_type(f"{path}: not a regular file (a FIFO or a device); expected a TOML file")
    if path.is_file() and path.stat().st_size > MAX_TOML_BYTES:
        raise error_type(f"{path}: {path.stat().st_size / 2**20:.0f} MiB, above the limit of "
                         f"{MAX_TOML_BYTES / 2**20:.0f} MiB for a TOML file")
    try:
        with path.open("rb") as handle:
            return tomllib.load(handle)
    except FileNotFoundError:
        raise error_type(f"{path}: file not found") from None
    except IsADirectoryError:
        raise error_type(f"{path}: is a directory, expected a TOML file") from None
    except tomllib.TOMLDecodeError as error:
        raise error_type(f"{path}: invalid TOML: {error}") from None
    except UnicodeDecodeError as error:
        raise error_type(f"{path}: not UTF-8 text (byte {error.start}); TOML files are UTF-8") from None
    except OSError as error:
        raise error_type(f"{path}: cannot read: {error.strerror}") from None


class TomlTable:
    """A TOML table read field by field; unknown fields are refused with a suggestion.

    Parameters
    ----------
    data : dict
        The parsed table.
    where : str
        Location prefix for messages, e.g. ``"plant.toml: states[0]"``.
    """

    error: type[Exception] = TomlError
    """The error raised (a subclass sets its own)."""

    def __init__(self, data: Any, where: str):
        if not isinstance(data, dict):
            raise self.error(f"{where}: expected a table, got {_type_name(data)}")
        self.data = data
        self.where = where
        self._used: set[str] = set()

    def _field(self, key: str) -> str:
        if not re.fullmatch(r"[A-Za-z0-9_-]+", key):  # a quoted key (spaces, dots, newlines) as TOML writes it
            key = json.dumps(key)
        return f"{self.where}.{key}" if not self.where.endswith(":") else f"{self.where} {key}"

    def mark_used(self, *keys: str) -> None:
        """Count `keys` as read (fields the caller checks itself), so that :meth:`finish` accepts them."""
        self._used.update(keys)

    def _get(self, key: str, required: bool) -> Any:
        self._used.add(key)
        if key not in self.data:
            if required:
                raise self.error(f"{self._field(key)}: missing required field")
            return None
        return self.data[key]

    def string(self, key: str, default: str | None = None, *, required: bool = False) -> str | None:
        """A string field."""
        value = self._get(key, required)
        if value is None:
            return default
        if not isinstance(value, str) or not value:
            raise self.error(f"{self._field(key)}: expected a non-empty string, got {_show(value)}")
        return value

    def number(
        self,
        key: str,
        default: float | None = None,
        *,
        required: bool = False,
        positive: bool = False,
        nonnegative: bool = False,
    ) -> float | None:
        """A finite real field (integers accepted), optionally checked for sign."""
        value = self._get(key, required)
        if value is None:
            return default
        return check_number(value, self._field(key), positive=positive, nonnegative=nonnegative, error=self.error)

    def integer(self, key: str, default: int | None = None, *, required: bool = False, minimum: int | None = None,
                maximum: int | None = None, why: str = ""):
        """An integer field, optionally bounded (`why`: the reason for the upper bound, told with it)."""
        value = self._get(key, required)
        if value is None:
            return default
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(f"{self._field(key)}: expected an integer, got {_show(value)}")
        if minimum is not None and value < minimum:
            raise self.error(f"{self._field(key)}: expected an integer >= {minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise self.error(f"{self._field(key)}: {value} is above the limit {maximum}{'; ' + why if why else ''}")
        return value

    def boolean(self, key: str, default: bool | None = None) -> bool | None:
        """A boolean field."""
        value = self._get(key, False)
        if value is None:
            return default
        if not isinstance(value, bool):
            raise self.error(f"{self._field(key)}: expected true or false, got {_show(value)}")
        return value

    def strings(self, key: str, *, required: bool = False) -> list[str]:
        """An array of non-empty strings (empty when absent and not required)."""
        value = self._get(key, required)
        if value is None:
            return []
        if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
            raise self.error(f"{self._field(key)}: expected an array of strings, got {_show(value)}")
        return list(value)

    def table(self, key: str, *, required: bool = False) -> "TomlTable":
        """A sub-table (an empty one when absent and not required)."""
        value = self._get(key, required)
        return type(self)({} if value is None else value, self._field(key))

    def tables(self, key: str, *, required: bool = False) -> list["TomlTable"]:
        """An array of tables (``[[key]]``)."""
        value = self._get(key, required)
        if value is None:
            return []
        if not isinstance(value, list):
            raise self.error(f"{self._field(key)}: expected an array of tables, got {_type_name(value)}")
        return [type(self)(item, f"{self._field(key)}[{i}]") for i, item in enumerate(value)]

    def numbers_by_name(self, key: str, *, required: bool = False) -> dict[str, float]:
        """A table mapping names to finite numbers, e.g. ``{ Q = 10.0 }``."""
        sub = self.table(key, required=required)
        return {name: sub.number(name, required=True) for name in list(sub.data)}

    def settings(self, cls, *, base=None, check=None, fields=None):
        """An instance of the frozen dataclass `cls`: its fields this table names, the rest from `base`.

        Each field is read by its annotation (``int``, ``float``, ``bool``, ``str``,
        ``tuple[float, ...]``, each maybe ``| None``: TOML has no null, so None stays a default
        only), so that defaults and allowed values live in one place, the dataclass; then
        `check(instance)` (default: the dataclass's own ``check()``) runs, and the ValueError it
        raises, naming the field, is reported against this table.  `fields` limits the fields read
        (default: all).

        Raises
        ------
        TomlError
            (:attr:`error`) Naming the table's field.
        """
        hints = typing.get_type_hints(cls)
        names = [f.name for f in dataclasses.fields(cls) if fields is None or f.name in fields]
        values = {name: self._typed(name, hints[name]) for name in names if name in self.data}
        self.mark_used(*names)  # known fields, so that finish() suggests them
        instance = dataclasses.replace(base if base is not None else cls(), **values)
        try:
            (check or (lambda settings: settings.check()))(instance)
        except self.error:
            raise
        except ValueError as error:
            where = self.where if self.where.endswith(":") else self.where + "."
            raise self.error(f"{where}{'' if where.endswith('.') else ' '}{error}") from None
        return instance

    def _typed(self, key: str, annotation) -> Any:
        """The field `key` read as `annotation` says (see :meth:`settings`)."""
        options = typing.get_args(annotation) if isinstance(annotation, types.UnionType) else (annotation,)
        kind = next(option for option in options if option is not type(None))
        if kind is bool:
            return self.boolean(key)
        if kind is int:
            return self.integer(key)
        if kind is float:
            return self.number(key)
        if kind is str:
            return self.string(key)
        if typing.get_origin(kind) is tuple and all(a in (float, Ellipsis) for a in typing.get_args(kind)):
            value = self._get(key, True)
            arity = None if Ellipsis in typing.get_args(kind) else len(typing.get_args(kind))
            if not isinstance(value, list) or (arity is not None and len(value) != arity):
                expected = "an array of numbers" if arity is None else f"an array of {arity} numbers"
                raise self.error(f"{self._field(key)}: expected {expected}, got {_show(value)}")
            return tuple(check_number(v, f"{self._field(key)}[{i}]", error=self.error) for i, v in enumerate(value))
        raise TypeError(f"{key}: a field of type {annotation} cannot be read from TOML")

    def check_known(self, keys) -> None:
        """Refuse unknown fields before reading any (so a misspelt required field gets a suggestion)."""
        for key in self.data:
            if key not in keys:
                close = difflib.get_close_matches(key, sorted(keys), n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                raise self.error(f"{self._field(key)}: unknown field{hint}; known fields: {', '.join(sorted(keys))}")

    def finish(self) -> None:
        """Refuse any field that was not read, suggesting the closest known one."""
        for key in self.data:
            if key not in self._used:
                close = difflib.get_close_matches(key, sorted(self._used), n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                known = ", ".join(sorted(self._used)) or "none"
                raise self.error(f"{self._field(key)}: unknown field{hint}; known fields: {known}")


def check_number(value: Any, field: str, *, positive: bool = False, nonnegative: bool = False,
                 error: type[Exception] = TomlError) -> float:
    """Check that `value` is a finite real number (with optional sign) and return it as float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise error(f"{field}: expected a number, got {_show(value)}")
    value = float(value)
    if not math.isfinite(value):
        raise error(f"{field}: expected a finite number, got {value}")
    if positive and value <= 0:
        raise error(f"{field}: expected a number > 0, got {value:g}")
    if nonnegative and value < 0:
        raise error(f"{field}: expected a number >= 0, got {value:g}")
    return value


def _type_name(value: Any) -> str:
    return {dict: "a table", list: "an array", str: "a string", bool: "a boolean"}.get(
        type(value), type(value).__name__
    )


def _show(value: Any) -> str:
    return f"{_type_name(value)} {value!r}" if not isinstance(value, (dict, list)) else _type_name(value)
