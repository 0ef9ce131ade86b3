"""Session logs: the `Sessions` arrays, readers, writers and validation (SPEC section 1)."""

from coadapt.logs._formats import LOG_SUFFIXES, suffix as log_suffix
from coadapt.logs.io import count_rows, read_logs, write_logs
from coadapt.logs.sessions import Sessions, sessions_from_arrays, take_participants
from coadapt.logs.validate import LogError, validate_logs

__all__ = ["LOG_SUFFIXES", "LogError", "Sessions", "count_rows", "log_suffix", "read_logs", "sessions_from_arrays", "take_participants", "validate_logs",
           "write_logs"]
