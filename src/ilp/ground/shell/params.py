"""The shell's query parameters, checked strictly: each at most once, and only those a request
takes (a typo is a 400 naming it, not a silently ignored option)."""

from __future__ import annotations

from collections.abc import Collection

from starlette.requests import HTTPConnection

from ilp.errors import InputError

__all__ = ["strict_query"]


def strict_query(conn: HTTPConnection, allowed: Collection[str]) -> dict[str, str]:
    """A request's query parameters, each at most once and each one the request takes
    (``token`` is the access check's and left out).

    Parameters
    ----------
    conn : HTTPConnection
        The request or WebSocket.
    allowed : collection of str
        The names it takes.

    Returns
    -------
    dict of str to str

    Raises
    ------
    InputError
        If one is unknown or repeated.
    """
    params: dict[str, str] = {}
    for key, value in conn.query_params.multi_items():
        if key == "token":
            continue
        if key not in allowed:
            takes = ", ".join(sorted(allowed)) or "none"
            raise InputError(f"unknown parameter {key[:60]!r} (this request takes: {takes})")
        if key in params:
            raise InputError(f"{key}: given more than once")
        params[key] = value
    return params
