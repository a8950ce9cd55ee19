"""Opaque page tokens for lists that are newest first.

A token names the last item a page held, by its ``(created_at, id)``; the next page is the
items strictly older, read from the record index (:mod:`service.record_index`). Jobs and
logs that arrive while a client pages come before its first page and shift nothing after it,
where an offset would repeat an item for every arrival.
"""

from __future__ import annotations

import base64
import binascii
import json
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from typing import Generic, Protocol, TypeVar

from service.record_index import Position, RecordIndex, score_of


class Listed(Protocol):
    @property
    def id(self) -> str: ...

    @property
    def created_at(self) -> datetime: ...


T = TypeVar("T", bound=Listed)

MAX_TOKEN_CHARS = 200


class BadPageToken(ValueError):
    """A ``page_token`` this service did not write (the API answers it as the request's
    ``query.page_token`` problem, :func:`service.problems.install`)."""


def token_of(item: Listed) -> str:
    raw = json.dumps([item.created_at.isoformat(), item.id], separators=(",", ":")).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def position_of(token: str) -> tuple[datetime, str]:
    """The ``(created_at, id)`` a token names.

    Raises:
        BadPageToken: ``token`` is not one :func:`token_of` wrote.
    """
    if len(token) > MAX_TOKEN_CHARS:
        raise BadPageToken("not a page token of this service (too long)")
    try:
        raw = base64.urlsafe_b64decode(token + "=" * (-len(token) % 4))
        created, item_id = json.loads(raw)
        when = datetime.fromisoformat(created)
    except (binascii.Error, ValueError, TypeError) as exc:
        raise BadPageToken("not a page token of this service") from exc
    if when.tzinfo is None:
        raise BadPageToken("not a page token of this service (a time without its zone)")
    return when, str(item_id)


@dataclass
class Page(Generic[T]):
    items: list[T]
    next_token: str | None
    total: int
    """Entries the index holds for the list (one being written or deleted included)."""


def index_page(
    index: RecordIndex,
    keys: list[str],
    token: str | None,
    limit: int,
    load: Callable[[str], T | None],
) -> Page[T]:
    """The ``limit`` items after ``token`` of the list the intersection of ``keys`` holds,
    newest first, and the token of the page after (``None`` at the end). ``load`` reads one
    id's record, ``None`` to skip it (gone, or no longer matching the list); only the page's
    records (and skipped ones) are read.

    Raises:
        BadPageToken: ``token`` is not one :func:`token_of` wrote.
    """
    position: Position | None = None
    if token is not None:
        created, item_id = position_of(token)
        position = (score_of(created), item_id)
    total = index.count(keys)
    chosen: list[T] = []
    more = False
    while not more:
        batch = index.after(keys, position, limit + 1 - len(chosen))
        if not batch:
            break
        for entry in batch:
            position = entry
            item = load(entry[1])
            if item is None:
                continue
            if len(chosen) == limit:
                more = True
                break
            chosen.append(item)
    return Page(chosen, token_of(chosen[-1]) if more else None, total)
