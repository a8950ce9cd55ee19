"""Opaque page tokens for lists that are newest first.

A token names the last item a page held, by its ``(created_at, id)``; the next page is the
items strictly older. Jobs and logs that arrive while a client pages come before its first
page and shift nothing after it, where an offset would repeat an item for every arrival.
"""

from __future__ import annotations

import base64
import binascii
import json
from collections.abc import Sequence
from datetime import datetime
from typing import Protocol, TypeVar

from fastapi.exceptions import RequestValidationError


class Listed(Protocol):
    @property
    def id(self) -> str: ...

    @property
    def created_at(self) -> datetime: ...


T = TypeVar("T", bound=Listed)

MAX_TOKEN_CHARS = 200


class BadPageToken(ValueError):
    """A ``page_token`` this service did not write."""


def token_of(item: Listed) -> str:
    raw = json.dumps([item.created_at.isoformat(), item.id], separators=(",", ":")).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def _position(token: str) -> tuple[datetime, str]:
    if len(token) > MAX_TOKEN_CHARS:
        raise BadPageToken("not a page token of this service (too long)")
    try:
        raw = base64.urlsafe_b64decode(token + "=" * (-len(token) % 4))
        created, item_id = json.loads(raw)
        return datetime.fromisoformat(created), str(item_id)
    except (binascii.Error, ValueError, TypeError) as exc:
        raise BadPageToken("not a page token of this service") from exc


def page(items: Sequence[T], token: str | None, limit: int) -> tuple[list[T], str | None]:
    """The ``limit`` items after ``token`` (from the start without one) of ``items``, which
    are sorted newest first, and the token of the page after, ``None`` at the end.

    Raises:
        BadPageToken: ``token`` is not one :func:`token_of` wrote.
    """
    start = 0
    if token is not None:
        created, item_id = _position(token)
        try:
            after = [(i.created_at, i.id) < (created, item_id) for i in items]
        except TypeError as exc:  # a naive time in a forged token
            raise BadPageToken("not a page token of this service") from exc
        start = after.index(True) if True in after else len(items)
    chosen = list(items[start : start + limit])
    more = start + limit < len(items)
    return chosen, (token_of(chosen[-1]) if more and chosen else None)


def query_page(items: Sequence[T], token: str | None, limit: int) -> tuple[list[T], str | None]:
    """:func:`page` for a route: a bad token is the request's ``query.page_token`` problem."""
    try:
        return page(items, token, limit)
    except BadPageToken as exc:
        problem = {"loc": ("query", "page_token"), "msg": str(exc), "type": "value_error"}
        raise RequestValidationError([problem]) from exc
