"""Parsing one trajectory file into float64 columns (official names), nothing converted yet.

CSV (plain, or compressed and decompressed in memory within the limits of
:mod:`citysim_twin.io.compressed`): a polars lazy scan of only the used columns as float64, on
all cores ("nan" and "inf" cells parse as such; the validation drops those rows with a warning).
When polars cannot parse a cell (text, "NA", "null", …), finds an empty one (a short, ragged row
looks like that to polars) or the file's comma count is not (fields − 1) × (rows + 1) (a row with
more fields than the header: polars ignores the extra ones), pyarrow reads the file again to
name every bad row and cell: rows with the wrong field count, text in numeric columns (errors);
empty and null-like cells become NaN (dropped rows, warned). A Parquet file in CitySim's schema
is read with pyarrow.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import polars as pl
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from citysim_twin.errors import DataValidationError, Problem, UserInputError
from citysim_twin.io.citysim.columns import check_header, header_columns, read_columns
from citysim_twin.io.citysim.report import row_problems
from citysim_twin.io.compressed import is_compressed, read_bounded

BLANK_TEXT: tuple[str, ...] = ("nan", "null", "na")
"""Cell texts (lower case) that mean "no value" rather than "not a number"."""

COUNT_CHUNK_BYTES = 1 << 20
"""Read size of the comma count [bytes]: a chunk that stays in cache counts twice as fast as 16 MiB."""
COMMA = ord(",")
CsvSource = Path | bytes
"""What the CSV parsers read: a plain file's path, or a compressed file's decompressed bytes."""


def _csv_source(path: Path) -> CsvSource:
    """``path`` itself, or its content decompressed within bounds (raises on a bomb or damage)."""
    return read_bounded(path) if is_compressed(path) else path


def _arrow_input(source: CsvSource) -> Path | pa.BufferReader:
    return source if isinstance(source, Path) else pa.BufferReader(source)


def read_raw(path: Path, source: str) -> tuple[pl.DataFrame, list[Problem]]:
    """The used (and Lat/Lon) columns of one CitySim file as a float64 frame under their
    official names, and the header warnings. Raises :class:`DataValidationError` on errors."""
    table = None
    if path.suffix == ".parquet":
        try:
            table = pq.read_table(path)
        except (OSError, pa.ArrowException) as exc:
            raise UserInputError(f"{source}: cannot read Parquet: {exc}") from None
        names = table.column_names
    else:
        names = header_columns(path)
    mapping, errors, warnings = check_header(source, names)
    if errors:
        raise DataValidationError(errors)
    mapping = read_columns(mapping)
    if table is not None:
        arrays, errors = _columns_from_table(table.select(list(mapping.values())), mapping, source)
    else:
        data = _csv_source(path)
        # the comma count (numpy releases the GIL) runs beside polars' parse of the columns
        with ThreadPoolExecutor(max_workers=1) as pool:
            commas = pool.submit(_comma_count, data)
            frame = _scan_csv(data, mapping)
            n_commas = commas.result()
        if frame is not None and n_commas == (len(names) - 1) * (frame.height + 1):
            return frame, warnings
        arrays, errors = _read_csv_checked(data, mapping, source)
    if errors:
        raise DataValidationError(errors)
    return pl.DataFrame([pl.Series(name, a, pl.Float64) for name, a in arrays.items()]), warnings


def _scan_csv(data: CsvSource, mapping: dict[str, str]) -> pl.DataFrame | None:
    """Fast path: the mapped columns as float64 under their official names, or None when the
    file needs the checking reader (a parse failure or any empty cell)."""
    names = list(mapping.values())
    try:
        frame = (
            pl.scan_csv(data, schema_overrides={n: pl.Float64 for n in names})
            .select([pl.col(name).alias(official) for official, name in mapping.items()])
            .collect()
        )
    except (pl.exceptions.PolarsError, OSError, ValueError):
        return None
    if frame.width != len(names) or any(frame.null_count().row(0)):
        return None
    return frame


def _comma_count(data: CsvSource) -> int:
    """Commas in a CSV (header included), counted by numpy in chunks: a blank line has none, so
    a file whose every row has the header's field count has (fields − 1) × (rows + 1)."""
    if isinstance(data, bytes):
        whole = np.frombuffer(data, np.uint8)
        return sum(int(np.count_nonzero(whole[i:i + COUNT_CHUNK_BYTES] == COMMA))
                   for i in range(0, len(whole), COUNT_CHUNK_BYTES))
    total = 0
    buffer = bytearray(COUNT_CHUNK_BYTES)
    with open(data, "rb", buffering=0) as fh:
        while n := fh.readinto(buffer):
            total += int(np.count_nonzero(np.frombuffer(buffer, np.uint8, n) == COMMA))
    return total


def _columns_from_table(table: pa.Table, mapping: dict[str, str], source: str
                        ) -> tuple[dict[str, np.ndarray], list[Problem]]:
    """Official name → float64 numpy array; errors for non-numeric cells and columns."""
    arrays: dict[str, np.ndarray] = {}
    errors: list[Problem] = []
    for official, name in mapping.items():
        col = table.column(name)
        if pa.types.is_integer(col.type) or pa.types.is_floating(col.type) or pa.types.is_null(col.type):
            arrays[official] = col.to_numpy().astype(np.float64, copy=False) if len(col) else np.zeros(0)
        elif pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
            text = col.to_numpy(zero_copy_only=False)
            values = pd.to_numeric(pd.Series(text), errors="coerce")
            raw = pd.Series(text).astype("string").str.strip()
            blank = raw.isna() | raw.eq("") | raw.str.lower().isin(list(BLANK_TEXT))
            bad = np.flatnonzero((values.isna() & ~blank).to_numpy())
            if len(bad):
                shown = raw.iloc[bad[0]]
                errors += row_problems(source, bad + 1, name, f"not a number (e.g. {shown!r})")
            arrays[official] = values.to_numpy(np.float64)
        else:
            errors.append(Problem(source, f"column has type {col.type}, expected numbers", column=name))
    return arrays, errors


def _read_csv_checked(data: CsvSource, mapping: dict[str, str], source: str
                      ) -> tuple[dict[str, np.ndarray], list[Problem]]:
    """The pyarrow path: typed read first; when that fails, a read as text that names every
    ragged row and every cell that is not a number."""
    wanted = {name: pa.float64() for name in mapping.values()}
    read_opts = pacsv.ReadOptions(use_threads=True)  # 1 MiB blocks: least CPU (measured)
    conv = pacsv.ConvertOptions(column_types=wanted, include_columns=list(wanted),
                                strings_can_be_null=True)
    try:
        table = pacsv.read_csv(_arrow_input(data), read_options=read_opts, convert_options=conv)
        return _columns_from_table(table, mapping, source)
    except pa.ArrowInvalid:
        pass  # locate every bad cell / row below
    errors: list[Problem] = []

    def bad_row(row: pacsv.InvalidRow) -> str:
        where = f"row {row.number - 1}" if row.number is not None else "a row"
        errors.append(Problem(source, f"{where} has {row.actual_columns} field(s), expected "
                              f"{row.expected_columns}: {row.text[:60]!r}",
                              None if row.number is None else row.number - 1))
        return "skip"

    conv = pacsv.ConvertOptions(column_types={n: pa.string() for n in wanted},
                                include_columns=list(wanted), strings_can_be_null=True)
    try:
        table = pacsv.read_csv(
            _arrow_input(data), read_options=pacsv.ReadOptions(use_threads=False),
            parse_options=pacsv.ParseOptions(invalid_row_handler=bad_row), convert_options=conv,
        )
    except pa.ArrowInvalid as exc:
        raise DataValidationError(errors + [Problem(source, f"not a readable CSV: {exc}")]) from None
    if errors:
        raise DataValidationError(errors)
    return _columns_from_table(table, mapping, source)
