"""Limits a studio child process sets on itself first (parse_child.py, prepare_child.py).

Imported before anything heavy, so that the address-space cap applies to every later
allocation; it imports only the standard library.
"""

from __future__ import annotations

import os


def limit_self(memory_env: str, default_mb: float) -> None:
    """Cap this process's address space at ``$memory_env`` MB (``default_mb`` when unset) and
    lower its priority below the server's; where the platform has no such limits, do nothing."""
    try:
        import resource

        limit = int(float(os.environ.get(memory_env, str(default_mb))) * 2**20)
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        os.nice(5)
    except (ImportError, ValueError, OSError):
        pass
