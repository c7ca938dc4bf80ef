"""torquelab's Python client: run, sweep, tune and compare robot controllers on
a torquelab service, with results as pandas or polars DataFrames.

    >>> from torquelab import Client
    >>> with Client("http://127.0.0.1:8080") as tl:
    ...     result = tl.run("paper-case-3-reproduced")
    ...     result.metrics

See the package's README for more.
"""

from .client import Client, Job, Preset, Result, series_dataset, study_dataset
from .errors import (
    Conflict,
    FieldError,
    InvalidRequest,
    NotFound,
    TooManyRequests,
    TorqueLabError,
    Unauthorized,
    Unavailable,
)

__version__ = "0.1.0"

__all__ = [
    "Client",
    "Conflict",
    "FieldError",
    "InvalidRequest",
    "Job",
    "NotFound",
    "Preset",
    "Result",
    "TooManyRequests",
    "TorqueLabError",
    "Unauthorized",
    "Unavailable",
    "series_dataset",
    "study_dataset",
]
