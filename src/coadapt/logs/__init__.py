"""Session logs: the `Sessions` arrays, readers, writers and validation (SPEC section 1)."""

from coadapt.logs.sessions import Sessions, sessions_from_arrays

__all__ = ["Sessions", "sessions_from_arrays"]
