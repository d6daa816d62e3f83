"""Streaming multipart upload with the size limit enforced while the bytes arrive.

Starlette's form parser spools a whole file before the endpoint sees it; an upload limit
must instead stop writing as soon as the file part passes the limit. :func:`receive_upload`
feeds the request stream to python-multipart's push parser and writes the ``file`` part to
a temporary file, checking the extension as soon as the part's headers are in (415) and
the size on every chunk (413). After a violation the rest of the body is drained (up to a
bound) and discarded, so that the client reads the error instead of a connection reset.
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
import unicodedata
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath

from fastapi import Request
from python_multipart.multipart import MultipartParser, parse_options_header

from app.disk import disk_full_detail, is_disk_full

__all__ = ["UploadError", "ReceivedFile", "receive_upload", "sanitise_filename"]

_MAX_TEXT_FIELD = 4096
_DRAIN_FACTOR = 2  # after a violation, read at most this many times the limit before giving up


class UploadError(Exception):
    """A rejected upload: HTTP ``status`` and a message."""

    def __init__(self, status: int, detail: str):
        super().__init__(detail)
        self.status, self.detail = status, detail


@dataclass
class ReceivedFile:
    """The ``file`` part written to ``path`` (a temporary file the caller moves or deletes)."""

    path: Path
    filename: str
    extension: str
    size_bytes: int
    sha256: str
    fields: dict[str, str] = field(default_factory=dict)


def sanitise_filename(name: str | None) -> str:
    """A safe display name from a client filename: base name only, no control or path
    characters, at most 128 characters (``"upload"`` when nothing is left)."""
    name = unicodedata.normalize("NFKC", name or "")
    name = PureWindowsPath(PurePosixPath(name).name).name
    name = "".join(ch for ch in name if unicodedata.category(ch)[0] != "C")
    name = re.sub(r"[^\w.\- ()+]", "_", name).strip(" .")
    if len(name) > 128:
        stem, dot, ext = name.rpartition(".")
        name = (stem[: 120 - len(ext)] + "." + ext) if dot and len(ext) <= 8 else name[:128]
    return name or "upload"


async def receive_upload(
    request: Request,
    *,
    max_bytes: int,
    allowed_extensions: tuple[str, ...],
    tmp_dir: Path,
    file_field: str = "file",
    drain_bytes: int | None = None,
) -> ReceivedFile:
    """Receive a ``multipart/form-data`` upload; raise :class:`UploadError` (400/413/415/422)."""
    ctype, params = parse_options_header(request.headers.get("content-type"))
    if ctype != b"multipart/form-data":
        raise UploadError(415, "the upload must be multipart/form-data with the file in a part named 'file'")
    boundary = params.get(b"boundary")
    if not boundary or len(boundary) > 200:
        raise UploadError(400, "multipart/form-data without a valid boundary")
    declared = request.headers.get("content-length")
    drain_limit = _DRAIN_FACTOR * max_bytes + 1024 * 1024 if drain_bytes is None else drain_bytes
    if declared is not None and declared.isdigit() and int(declared) > max_bytes + 64 * 1024:
        if int(declared) <= drain_limit:  # read it so that the client reads the 413; beyond, close
            await _drain(request, limit=drain_limit)
        raise UploadError(413, f"the upload is {int(declared)} bytes; the limit is {max_bytes} bytes")

    tmp_dir.mkdir(parents=True, exist_ok=True)
    state = _PartState(max_bytes=max_bytes, allowed=allowed_extensions, tmp_dir=tmp_dir, file_field=file_field)
    parser = MultipartParser(boundary, state.callbacks(), max_header_count=16, max_header_size=8192)
    total = 0
    try:
        async for chunk in request.stream():
            total += len(chunk)
            if state.error is None and total > max_bytes + 64 * 1024:  # non-file parts count too
                state.error = UploadError(413, f"the upload exceeds the limit of {max_bytes} bytes")
            if state.error is not None:
                if total > drain_limit:
                    break
                continue
            try:
                parser.write(chunk)
            except UploadError:
                pass  # recorded in state.error; keep draining so the client reads the answer
            except Exception as exc:  # python-multipart's parse errors
                state.error = _storage_or_parse_error(exc, tmp_dir)
        if state.error is None:
            try:
                parser.finalize()
            except Exception as exc:
                state.error = _storage_or_parse_error(exc, tmp_dir)
        if state.error is None and state.received is None:
            state.error = UploadError(
                422, f"{file_field}: missing (send the structure as a part named '{file_field}' with a filename)"
            )
        if state.error is not None:
            raise state.error
        received = state.received
        received.fields = state.fields
        return received
    except BaseException:
        state.discard()
        raise


def _storage_or_parse_error(exc: Exception, tmp_dir: Path) -> UploadError:
    if is_disk_full(exc):
        return UploadError(507, disk_full_detail(tmp_dir, "the upload could not be stored"))
    return UploadError(400, f"malformed multipart body: {exc}")


async def _drain(request: Request, *, limit: int) -> None:
    read = 0
    async for chunk in request.stream():
        read += len(chunk)
        if read > limit:
            break


class _PartState:
    """python-multipart callbacks collecting headers, text fields and the file part."""

    def __init__(self, *, max_bytes: int, allowed: tuple[str, ...], tmp_dir: Path, file_field: str):
        self.max_bytes, self.allowed, self.tmp_dir, self.file_field = max_bytes, allowed, tmp_dir, file_field
        self.error: UploadError | None = None
        self.fields: dict[str, str] = {}
        self.received: ReceivedFile | None = None
        self._headers: dict[bytes, bytes] = {}
        self._field, self._value = b"", b""
        self._part_name: str | None = None
        self._part_filename: str | None = None
        self._text: bytearray | None = None
        self._fh = None
        self._path: Path | None = None
        self._size = 0
        self._hash = None

    def callbacks(self) -> dict:
        return {
            "on_part_begin": self._part_begin,
            "on_header_field": self._header_field,
            "on_header_value": self._header_value,
            "on_header_end": self._header_end,
            "on_headers_finished": self._headers_finished,
            "on_part_data": self._part_data,
            "on_part_end": self._part_end,
        }

    def _part_begin(self) -> None:
        self._headers = {}
        self._part_name = self._part_filename = None
        self._text = None

    def _header_field(self, data: bytes, start: int, end: int) -> None:
        self._field += data[start:end]

    def _header_value(self, data: bytes, start: int, end: int) -> None:
        self._value += data[start:end]

    def _header_end(self) -> None:
        self._headers[self._field.lower()] = self._value
        self._field, self._value = b"", b""

    def _headers_finished(self) -> None:
        disposition, options = parse_options_header(self._headers.get(b"content-disposition"))
        if disposition != b"form-data" or b"name" not in options:
            self._fail(400, "multipart part without a Content-Disposition form-data name")
            return
        self._part_name = options[b"name"].decode("utf-8", "replace")
        filename = options.get(b"filename")
        if self._part_name != self.file_field or filename is None:
            self._text = bytearray()
            return
        if self.received is not None or self._fh is not None:
            self._fail(422, f"{self.file_field}: send exactly one file per upload")
            return
        self._part_filename = sanitise_filename(filename.decode("utf-8", "replace"))
        ext = os.path.splitext(self._part_filename)[1].lower()
        if ext not in self.allowed:
            shown = ext or "(none)"
            self._fail(415, f"file type {shown} is not accepted; allowed: {', '.join(self.allowed)}")
            return
        fd, name = tempfile.mkstemp(prefix="upload-", suffix=ext, dir=self.tmp_dir)
        self._fh = os.fdopen(fd, "wb")
        self._path = Path(name)
        self._size = 0
        self._hash = hashlib.sha256()

    def _part_data(self, data: bytes, start: int, end: int) -> None:
        if self.error is not None:
            return
        chunk = data[start:end]
        if self._fh is not None:
            self._size += len(chunk)
            if self._size > self.max_bytes:
                self._fail(413, f"the file exceeds the upload limit of {self.max_bytes} bytes")
                return
            self._fh.write(chunk)
            self._hash.update(chunk)
        elif self._text is not None:
            self._text += chunk
            if len(self._text) > _MAX_TEXT_FIELD:
                self._fail(422, f"{self._part_name}: longer than {_MAX_TEXT_FIELD} bytes")

    def _part_end(self) -> None:
        if self.error is not None:
            return
        if self._fh is not None:
            self._fh.close()
            self._fh = None
            ext = os.path.splitext(self._part_filename)[1].lower()
            self.received = ReceivedFile(
                path=self._path,
                filename=self._part_filename,
                extension=ext,
                size_bytes=self._size,
                sha256=self._hash.hexdigest(),
            )
            if self._size == 0:
                self._fail(422, f"{self.file_field}: the file is empty")
        elif self._text is not None and self._part_name is not None:
            self.fields[self._part_name] = self._text.decode("utf-8", "replace")

    def _fail(self, status: int, detail: str) -> None:
        if self.error is None:
            self.error = UploadError(status, detail)
        raise self.error

    def discard(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        for path in (self._path, self.received.path if self.received else None):
            if path is not None:
                Path(path).unlink(missing_ok=True)
