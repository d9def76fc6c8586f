"""Batch manifests: one row per job, read and checked completely before any job runs.

A manifest is a CSV file with a header row or a JSONL file with one object per line. Every
row names an ``input`` and an ``output`` and may set the options of the command it runs, under
the command's own option names (``--max-segments`` is the column ``max_segments``); an
omitted option (an empty CSV cell, a missing or null JSON key) takes the command's default.
``id`` is an optional label for the results file (default: the row's line number).

    generate: samples seed sampler steps guidance text_guidance max_segments model body_model
    convert:  format goals goal start cell option trust_pickle

``goal`` and ``option`` hold several values: a JSON list of strings, or in CSV one cell
with the values separated by ``|``. Relative paths are relative to the manifest's folder (so
a manifest and its files move together, and workers with another working folder find them).

Anything wrong with the manifest itself (syntax, unknown columns, wrong types, two rows
writing one output) is an ``InputError`` naming the file and line, so a batch with a typo
fails at once instead of an hour in; a problem with a row's files is that row's failure.
"""

from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from scenic_usd.errors import InputError
from scenic_usd.stage.contract import USD_SUFFIXES

KINDS = ("convert", "generate")
REQUIRED = ("input", "output")

# column -> type: str, path (resolved against the manifest's folder), int, float, bool or list
COLUMNS = {
    "generate": {"samples": "int", "seed": "int", "sampler": "str", "steps": "int", "guidance": "bool",
                 "text_guidance": "float", "max_segments": "int", "model": "path", "body_model": "path"},
    "convert": {"format": "str", "goals": "path", "goal": "list", "start": "str", "cell": "float",
                "option": "list", "trust_pickle": "bool"},
}
LIST_SEPARATOR = "|"
_TRUE, _FALSE = ("1", "true", "yes"), ("0", "false", "no")


@dataclass(frozen=True)
class Row:
    """One job: absolute input and output paths and the typed options the row sets."""

    index: int  # position among the manifest's rows, from 0
    id: str
    input: str
    output: str
    options: dict = field(default_factory=dict)
    where: str = ""  # "manifest.csv:4", for messages


def read_manifest(path: str | os.PathLike, kind: str) -> list[Row]:
    """Every row of the manifest at ``path`` for the command ``kind`` (convert or generate)."""
    path = Path(path)
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    records = _records(path)
    if not records:
        raise InputError(path, "the manifest has no rows")
    base = Path(os.path.abspath(path.parent))
    rows = [_row(i, line, record, kind, base, f"{path}:{line}") for i, (line, record) in enumerate(records)]
    _check_outputs(rows)
    return rows


def _records(path: Path) -> list[tuple[int, dict]]:
    """(line number, raw record) for each row; CSV values are strings, JSON values typed."""
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".jsonl", ".ndjson"):
        raise InputError(path, "a manifest is a .csv or .jsonl file")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except UnicodeDecodeError as exc:
        raise InputError(path, f"not UTF-8 text ({exc.reason})") from None
    return _csv_records(path, text) if suffix == ".csv" else _jsonl_records(path, text)


def _jsonl_records(path: Path, text: str) -> list[tuple[int, dict]]:
    out = []
    for line, raw in enumerate(text.splitlines(), 1):
        if not raw.strip():
            continue
        try:
            record = json.loads(raw)
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}:{line}", f"not valid JSON ({exc.msg})") from None
        if not isinstance(record, dict):
            raise InputError(f"{path}:{line}", "each line must be a JSON object")
        out.append((line, {k: v for k, v in record.items() if v is not None}))
    return out


def _csv_records(path: Path, text: str) -> list[tuple[int, dict]]:
    reader = csv.DictReader(text.splitlines())
    if not reader.fieldnames:
        return []
    header = [name.strip() for name in reader.fieldnames]
    if len(set(header)) != len(header):
        raise InputError(f"{path}:1", "a column name appears twice in the header")
    out = []
    for record in reader:
        line = reader.line_num
        if None in record:
            raise InputError(f"{path}:{line}", "more cells than the header has columns")
        values = {name: (value or "").strip() for name, value in zip(header, record.values())}
        if any(values.values()):
            out.append((line, {k: v for k, v in values.items() if v != ""}))
    return out


def _row(index: int, line: int, record: dict, kind: str, base: Path, where: str) -> Row:
    columns = {"id": "str", "input": "path", "output": "path", **COLUMNS[kind]}
    unknown = sorted(set(record) - set(columns))
    if unknown:
        raise InputError(where, f"unknown column {unknown[0]!r} for {kind} (known: {', '.join(columns)})")
    for name in REQUIRED:
        if name not in record:
            raise InputError(where, f"the row has no {name!r}")
    values = {name: _typed(raw, columns[name], name, base, where) for name, raw in record.items()}
    row = Row(index, str(values.pop("id", line)), values.pop("input"), values.pop("output"), values, where)
    _check_row(row, kind)
    return row


def _typed(raw, kind: str, name: str, base: Path, where: str):
    """A cell (CSV: a string) or JSON value as the column's type."""
    text = isinstance(raw, str)
    try:
        if kind in ("str", "path"):
            if not text:
                raise TypeError("a string")
            return os.path.abspath(base / Path(raw).expanduser()) if kind == "path" else raw
        if kind == "bool":
            if text and raw.lower() in _TRUE + _FALSE:
                return raw.lower() in _TRUE
            if isinstance(raw, bool):
                return raw
            raise TypeError("true or false")
        if kind == "list":
            items = [v.strip() for v in raw.split(LIST_SEPARATOR)] if text else raw
            if not isinstance(items, list) or not all(isinstance(v, str) for v in items):
                raise TypeError(f"a list of strings (in CSV: values separated by '{LIST_SEPARATOR}')")
            return items
        if isinstance(raw, bool) or not isinstance(raw, (str, int, float)):
            raise TypeError("a number")
        if kind == "int":
            if isinstance(raw, float) and not raw.is_integer():
                raise TypeError("a whole number")
            return int(raw)
        return float(raw)
    except (TypeError, ValueError) as exc:
        expected = str(exc) if isinstance(exc, TypeError) else f"a {'whole ' if kind == 'int' else ''}number"
        raise InputError(where, f"{name}: expected {expected}, got {raw!r}") from None


def _check_row(row: Row, kind: str) -> None:
    """What can be checked without opening files: output type, option values, the format."""
    if Path(row.output).suffix.lower() not in USD_SUFFIXES:
        raise InputError(row.where, f"output must end in one of {', '.join(USD_SUFFIXES)}")
    if row.output == row.input:
        raise InputError(row.where, "output is the input: batch rows write new files, so reruns can skip them")
    try:
        if kind == "generate":
            from scenic_usd.generate import GenerateOptions

            GenerateOptions(**row.options).check()
        elif "format" in row.options:
            from scenic_usd import converters

            converters.get(row.options["format"])
    except InputError as exc:
        raise InputError(row.where, f"{exc.where.lstrip('-').replace('-', '_')}: {exc.problem}") from None


def _check_outputs(rows: list[Row]) -> None:
    """Two rows writing one output (or one output's motion folder) would race each other."""
    seen: dict[str, Row] = {}
    for row in rows:
        stem = str(Path(row.output).with_suffix(""))
        if stem in seen:
            raise InputError(row.where, f"writes the same output as {seen[stem].where} ({Path(stem).name}.*)")
        seen[stem] = row
