"""The server's log lines: key=value text, or with --log-json one JSON object per line for
everything the process logs (start-up, request lines, warnings, tracebacks). No grpc here, so the
worker processes use the same format."""

from __future__ import annotations

import json
import logging
import sys
import threading
import time

from planner.errors import MAX_QUOTED_CHARS, clipped

# A line is bounded: client strings in it are already cut (planner.errors.quoted); a message or
# a traceback longer than these is cut too, keeping a traceback's end (where the error is).
MAX_MESSAGE_CHARS = 4000
MAX_TRACEBACK_CHARS = 16000
TEXT_FORMAT = "%(asctime)s %(levelname)s %(name)s %(message)s"


def _cut(text: str, limit: int, keep_end: bool = False) -> str:
    if len(text) <= limit:
        return text
    return f"...({len(text) - limit} characters cut)" + text[-limit:] if keep_end else text[:limit] + f"...({len(text) - limit} characters cut)"


class JsonFormatter(logging.Formatter):
    """One JSON object per record: time (UTC, ISO 8601), level, logger, message, the record's
    ``fields`` (a request line's keys) at the top level, and ``traceback`` when there is one."""

    def format(self, record: logging.LogRecord) -> str:
        entry: dict[str, object] = {
            "time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created)) + f".{int(record.msecs):03d}Z",
            "level": record.levelname,
            "logger": record.name,
            "message": _cut(record.getMessage(), MAX_MESSAGE_CHARS),
        }
        entry.update(getattr(record, "fields", {}))
        if record.exc_info:
            entry["traceback"] = _cut(self.formatException(record.exc_info), MAX_TRACEBACK_CHARS, keep_end=True)
        return json.dumps(entry, default=str)


class TextFormatter(logging.Formatter):
    """The plain format with the message cut to MAX_MESSAGE_CHARS (tracebacks follow as usual)."""

    def formatMessage(self, record: logging.LogRecord) -> str:
        record.message = _cut(record.message, MAX_MESSAGE_CHARS)
        return super().formatMessage(record)


def configure_logging(as_json: bool) -> None:
    """Root logging to stderr at INFO in one format; uncaught exceptions (main thread and
    others) and warnings are logged through it, so with ``as_json`` nothing else is written."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter() if as_json else TextFormatter(TEXT_FORMAT))
    root = logging.getLogger()
    for old in list(root.handlers):
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    logging.captureWarnings(True)
    crash_log = logging.getLogger("regrasp.crash")

    def log_uncaught(kind, value, traceback) -> None:
        crash_log.critical("uncaught %s", kind.__name__, exc_info=(kind, value, traceback))

    def log_thread_uncaught(args: threading.ExceptHookArgs) -> None:
        if args.exc_type is SystemExit:
            return
        name = args.thread.name if args.thread is not None else "?"
        crash_log.error("uncaught %s in thread %s", args.exc_type.__name__, name, exc_info=(args.exc_type, args.exc_value, args.exc_traceback))

    sys.excepthook = log_uncaught
    threading.excepthook = log_thread_uncaught


def log_value(value: object) -> str:
    """A value for a key=value line: as is when it is a plain token, else clipped and quoted as
    logfmt does (a JSON string: control characters and non-ASCII escaped), so spaces, "=" or a
    newline in a client's string cannot forge a field or a line."""
    text = str(value)
    if text and len(text) <= MAX_QUOTED_CHARS and all(c.isascii() and c.isprintable() and not c.isspace() and c not in "='\"\\" for c in text):
        return text
    return json.dumps(clipped(text))


class RequestLog:
    """One structured line per request: key=value by default (client strings quoted and cut,
    log_value), with --log-json the fields of one JSON object (JsonFormatter), on the servicer's logger."""

    def __init__(self, as_json: bool) -> None:
        self.as_json = as_json
        self._logger = logging.getLogger("regrasp.service")

    def emit(self, **fields: object) -> None:
        if self.as_json:
            # JSON escapes control characters itself; a long client string is only cut
            self._logger.info("request", extra={"fields": {k: clipped(v) if isinstance(v, str) else v for k, v in fields.items()}})
        else:
            self._logger.info(" ".join(f"{k}={log_value(v)}" for k, v in fields.items()))
