"""Session logs: the `Sessions` arrays, readers, writers and validation (SPEC section 1)."""

from coadapt.logs.io import read_logs, write_logs
from coadapt.logs.sessions import Sessions, sessions_from_arrays
from coadapt.logs.validate import LogError, validate_logs

__all__ = ["LogError", "Sessions", "read_logs", "sessions_from_arrays", "validate_logs", "write_logs"]
