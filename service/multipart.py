"""The file of a ``multipart/form-data`` upload (``curl -F file=@log.tar.gz``, a browser's
form), streamed out of the request body as it arrives.

Nothing is spooled or kept in memory but the parser's small buffers: the bytes of the part
named ``file`` go on to the same staging (and size cap) as a raw body; other parts may hold
at most ``MAX_OTHER_BYTES`` in all, and part headers are capped in number and size by the
parser, so a hostile body can cost neither memory nor disk beyond the upload limit.
"""

from __future__ import annotations

from collections.abc import AsyncIterator

from python_multipart.exceptions import MultipartParseError
from python_multipart.multipart import MultipartParser, parse_options_header

FIELD = "file"
MAX_OTHER_BYTES = 64 << 10
MAX_PARTS = 16
MAX_HEADER_BYTES = 8 << 10


class MultipartError(ValueError):
    """A multipart body that is malformed, or carries no single ``file`` part."""


def is_multipart(content_type: str | None) -> bool:
    return (content_type or "").split(";")[0].strip().lower() == "multipart/form-data"


async def file_part(chunks: AsyncIterator[bytes], content_type: str) -> AsyncIterator[bytes]:
    """The bytes of the ``file`` part of a multipart body, in order, as they arrive."""
    _, params = parse_options_header(content_type)
    boundary = params.get(b"boundary")
    if not boundary:
        raise MultipartError("multipart/form-data without a boundary")
    out: list[bytes] = []
    state = {"parts": 0, "other": 0, "in_file": False, "files": 0, "done": False}
    header: dict[str, bytes] = {}
    field_name = bytearray()
    field_value = bytearray()

    def on_part_begin() -> None:
        state["parts"] += 1
        if state["parts"] > MAX_PARTS:
            raise MultipartError(f"more than {MAX_PARTS} parts")
        header.clear()

    def on_header_field(data: bytes, start: int, end: int) -> None:
        field_name.extend(data[start:end])

    def on_header_value(data: bytes, start: int, end: int) -> None:
        field_value.extend(data[start:end])

    def on_header_end() -> None:
        header[bytes(field_name).decode("latin-1").lower()] = bytes(field_value)
        field_name.clear()
        field_value.clear()

    def on_headers_finished() -> None:
        _, disposition = parse_options_header(header.get("content-disposition", b""))
        is_file = disposition.get(b"name") == FIELD.encode()
        if is_file:
            state["files"] += 1
            if state["files"] > 1:
                raise MultipartError(f"more than one part named {FIELD!r}")
        state["in_file"] = is_file

    def on_part_data(data: bytes, start: int, end: int) -> None:
        if state["in_file"]:
            out.append(bytes(data[start:end]))
            return
        state["other"] += end - start
        if state["other"] > MAX_OTHER_BYTES:
            raise MultipartError(f"parts other than {FIELD!r} exceed {MAX_OTHER_BYTES} bytes")

    def on_part_end() -> None:
        state["in_file"] = False

    def on_end() -> None:
        state["done"] = True

    parser = MultipartParser(
        boundary,
        {
            "on_part_begin": on_part_begin,
            "on_header_field": on_header_field,
            "on_header_value": on_header_value,
            "on_header_end": on_header_end,
            "on_headers_finished": on_headers_finished,
            "on_part_data": on_part_data,
            "on_part_end": on_part_end,
            "on_end": on_end,
        },
        max_header_count=8,
        max_header_size=MAX_HEADER_BYTES,
    )
    async for chunk in chunks:
        try:
            parser.write(chunk)
        except MultipartParseError as exc:
            raise MultipartError(f"not a readable multipart body ({exc})") from exc
        for piece in out:
            yield piece
        out.clear()
    try:
        parser.finalize()
    except MultipartParseError as exc:
        raise MultipartError(f"not a readable multipart body ({exc})") from exc
    if not state["done"]:
        raise MultipartError("the multipart body ends before its closing boundary")
    if not state["files"]:
        raise MultipartError(f"the multipart body has no part named {FIELD!r}")
