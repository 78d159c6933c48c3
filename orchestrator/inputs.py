"""Reading the files a user hands in (trajectory and input-schedule CSVs): regular files only, of a bounded size,
their rows as text, every fault one line naming the file (and the line)."""

from __future__ import annotations

import csv
import stat
from pathlib import Path

from .errors import UserError

__all__ = ["MAX_INPUT_BYTES", "regular_file", "read_csv_rows"]

#: The largest CSV read (256 MiB: about 2.5 million rows of a dozen columns; more is a historian export to cut).
MAX_INPUT_BYTES = 256 * 2**20


def regular_file(path: str | Path, what: str) -> Path:
    """`path` when it names a regular file of at most :data:`MAX_INPUT_BYTES`; else a UserError (a FIFO or device
    would block the reader or never end)."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise UserError(f"{path}: {what} not found") from None
    except OSError as error:
        raise UserError(f"{path}: cannot read the {what}: {error.strerror}") from None
    if not stat.S_ISREG(mode):
        kind = "a folder" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode) else "not a regular file"
        raise UserError(f"{path}: the {what} is {kind}; expected a regular file")
    size = path.stat().st_size
    if size > MAX_INPUT_BYTES:
        raise UserError(f"{path}: the {what} holds {size / 2**20:.0f} MiB, above the limit of "
                        f"{MAX_INPUT_BYTES / 2**20:.0f} MiB; cut it into shorter files")
    return path


def read_csv_rows(path: str | Path, what: str) -> list[list[str]]:
    """The rows of a CSV file as text (a UTF-8 byte-order mark dropped); a malformed row (an unclosed quote, a field
    over the csv module's limit) is a UserError naming the file and its line."""
    path = regular_file(path, what)
    try:
        with path.open(newline="", encoding="utf-8-sig") as handle:
            reader = csv.reader(handle)
            try:
                return list(reader)
            except csv.Error as error:
                raise UserError(f"{path}: line {reader.line_num}: not a valid CSV row ({error})") from None
    except UnicodeDecodeError as error:
        raise UserError(f"{path}: cannot read the {what}: not UTF-8 text (byte {error.start})") from None
    except OSError as error:
        raise UserError(f"{path}: cannot read the {what}: {error.strerror}") from None
