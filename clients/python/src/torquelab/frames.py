"""Tables as pandas or polars DataFrames when installed, plain dicts otherwise.

A table in "dict" form is a dict of equal-length lists, column by column: what
``pandas.DataFrame(table)`` or ``polars.DataFrame(table)`` would take.
"""

from __future__ import annotations

import importlib.util
import io
from typing import Any, Literal, Mapping, Sequence

Frames = Literal["auto", "pandas", "polars", "dict"]
Table = Any  # a pandas or polars DataFrame, or a dict of lists

def _installed(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def resolve(frames: Frames) -> Literal["pandas", "polars", "dict"]:
    """The flavour ``frames`` stands for; "auto" takes pandas (with pyarrow), then polars, then dicts."""
    if frames == "auto":
        if _installed("pandas") and _installed("pyarrow"):
            return "pandas"
        if _installed("polars"):
            return "polars"
        return "dict"
    if frames == "pandas" and not (_installed("pandas") and _installed("pyarrow")):
        raise ImportError("frames='pandas' needs pandas and pyarrow: pip install 'torquelab[pandas]'")
    if frames == "polars" and not _installed("polars"):
        raise ImportError("frames='polars' needs polars: pip install 'torquelab[polars]'")
    if frames not in ("pandas", "polars", "dict"):
        raise ValueError(f"frames must be 'auto', 'pandas', 'polars' or 'dict', not {frames!r}")
    return frames


def from_columns(columns: Mapping[str, Sequence[Any]], flavour: str) -> Table:
    """A table from columns (a dict of equal-length lists)."""
    if flavour == "pandas":
        import pandas

        return pandas.DataFrame(dict(columns))
    if flavour == "polars":
        import polars

        return polars.DataFrame(dict(columns), strict=False)
    return {name: list(values) for name, values in columns.items()}


def from_parquet(data: bytes, flavour: str) -> Table:
    """A table from a Parquet file's bytes (pandas or polars only)."""
    if flavour == "pandas":
        import pyarrow.parquet

        return pyarrow.parquet.read_table(io.BytesIO(data)).to_pandas()
    if flavour == "polars":
        import polars

        return polars.read_parquet(io.BytesIO(data))
    raise ValueError("Parquet is read into pandas or polars only")


def concat(tables: list[Table], flavour: str) -> Table:
    """Tables of the same columns, one after the other."""
    if flavour == "pandas":
        import pandas

        return pandas.concat(tables, ignore_index=True)
    if flavour == "polars":
        import polars

        return polars.concat(tables, how="diagonal_relaxed")
    out: dict[str, list[Any]] = {}
    rows = 0
    for table in tables:
        n = len(next(iter(table.values()), []))
        for name in table:
            out.setdefault(name, [None] * rows)
        for name, values in out.items():
            values.extend(table.get(name, [None] * n))
        rows += n
    return out


def series_columns(series: Mapping[str, Any]) -> dict[str, list[float]]:
    """A result's recorded series as columns: ``t``, then ``NAME_J`` per joint
    (from 1) or ``NAME`` for a scalar series; the columns of the service's CSV."""
    columns: dict[str, list[float]] = {"t": list(series.get("t", []))}
    for name, value in series.items():
        if name == "t" or value is None:
            continue
        if value and isinstance(value[0], list):
            for j, column in enumerate(value):
                columns[f"{name}_{j + 1}"] = column
        else:
            columns[name] = value
    return columns


def metrics_columns(metrics: Mapping[str, Any]) -> dict[str, list[Any]]:
    """A result's metrics as columns, one row per joint (``joint`` from 1)."""
    joints = len(metrics.get("rms_error", []))
    columns: dict[str, list[Any]] = {"joint": list(range(1, joints + 1))}
    # The service's order of metrics (its JSON keeps it).
    columns.update({name: list(values) for name, values in metrics.items()})
    return columns


def run_rows(rows: Sequence[Mapping[str, Any]]) -> dict[str, list[Any]]:
    """A job's run table (RunRow JSON) as columns, one row per run and joint:
    the columns of the service's Parquet run table."""
    pointers: list[str] = []
    for row in rows:
        for p in row.get("parameters", []):
            if p["pointer"] not in pointers:
                pointers.append(p["pointer"])
    # The metrics' names and order, as the service sends them.
    names = next((list(r["metrics"]) for r in rows if r.get("metrics")), [])
    columns: dict[str, list[Any]] = {"run": [], "name": []}
    columns.update({p: [] for p in pointers})
    columns.update({"state": [], "message": [], "joint": []})
    columns.update({m: [] for m in names})
    for row in rows:
        metrics = row.get("metrics") or {}
        joints = len(metrics.get("rms_error", []))
        values = {p["pointer"]: p["value"] for p in row.get("parameters", [])}
        for j in range(max(joints, 1)):
            columns["run"].append(row["index"])
            columns["name"].append(row.get("name"))
            for p in pointers:
                columns[p].append(values.get(p))
            columns["state"].append(row["state"])
            columns["message"].append(row.get("message"))
            columns["joint"].append(j + 1 if joints else None)
            for m in names:
                columns[m].append(metrics[m][j] if joints and m in metrics else None)
    return columns


def long_series(run: int, series: Mapping[str, Any]) -> dict[str, list[Any]]:
    """One run's series in long format (``run``, ``series``, ``index``, ``t``,
    ``value``): the columns of the service's job series file."""
    t = series.get("t", [])
    out: dict[str, list[Any]] = {"run": [], "series": [], "index": [], "t": [], "value": []}
    for name, value in series.items():
        if name == "t" or value is None:
            continue
        per_column = value if value and isinstance(value[0], list) else [value]
        for j, column in enumerate(per_column):
            scalar = per_column is not value
            out["run"].extend([run] * len(t))
            out["series"].extend([name] * len(t))
            out["index"].extend([None if scalar else j + 1] * len(t))
            out["t"].extend(t)
            out["value"].extend(column)
    return out
