"""Sample tables on disk: the CSV the experiments write and the fit and diagnosis read."""

from firmware_py.data.samples import (
    COLUMNS,
    REQUIRED,
    DataError,
    Samples,
    check_time,
    read_csv,
    write_csv,
)

__all__ = ["COLUMNS", "REQUIRED", "DataError", "Samples", "check_time", "read_csv", "write_csv"]
