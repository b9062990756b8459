"""Message decoders by encoding: JSON built in; ROS 2 CDR and protobuf from optional extras."""

from __future__ import annotations

import contextlib
import importlib
import io
import json
from collections.abc import Callable
from typing import Any

from ichain_cli.errors import LogError

# message encoding -> (module providing a DecoderFactory, the ichain extra that installs it, what it is)
EXTRAS = {
    "cdr": ("mcap_ros2.decoder", "ros2", "ROS 2 CDR"),
    "protobuf": ("mcap_protobuf.decoder", "protobuf", "protobuf"),
}


class Decoders:
    """One decoder per channel of one file (schema ids are per file, and so are the factories' caches)."""

    def __init__(self, shown: str) -> None:
        self._shown = shown
        self._factories: dict[str, Any] = {}
        self._by_channel: dict[int, Callable[[bytes], Any]] = {}

    def for_channel(self, schema: Any, channel: Any) -> Callable[[bytes], Any]:
        decoder = self._by_channel.get(channel.id)
        if decoder is None:
            decoder = self._by_channel[channel.id] = self._make(schema, channel)
        return decoder

    def _make(self, schema: Any, channel: Any) -> Callable[[bytes], Any]:
        encoding = channel.message_encoding
        if encoding == "json":
            return json.loads
        if encoding not in EXTRAS:
            raise LogError(f"topic {channel.topic}: no decoder for message encoding {encoding!r}", file=self._shown,
                           hint=f"ichain decodes json, {', '.join(EXTRAS)}")
        module, extra, what = EXTRAS[encoding]
        if schema is not None and not schema.data:
            raise LogError(f"topic {channel.topic}: its {what} schema {schema.name!r} is empty (the recorder stored "
                           "no message definition), so its messages cannot be decoded", file=self._shown,
                           hint="re-record with a recorder that stores definitions, or rewrite the bag with them")
        factory = self._factories.get(encoding)
        if factory is None:
            try:
                factory = self._factories[encoding] = importlib.import_module(module).DecoderFactory()
            except ImportError as err:
                raise LogError(f"topic {channel.topic} is {what}; decoding it needs the '{extra}' extra",
                               file=self._shown, hint=f"pip install 'ichain[{extra}]'") from err
        try:
            # rosidl's parser prints its own "Error with: ..." line to stderr before raising: the one line
            # ichain prints is the error below
            with contextlib.redirect_stderr(io.StringIO()):
                decoder = factory.decoder_for(encoding, schema)
        except Exception as err:  # a schema the library cannot parse: its own exception types vary
            raise LogError(f"topic {channel.topic}: cannot parse its {what} schema "
                           f"{getattr(schema, 'name', '')!r}: {err}", file=self._shown) from err
        if decoder is None:
            raise LogError(f"topic {channel.topic}: {what} messages need a schema of the matching encoding, found "
                           f"{getattr(schema, 'encoding', None)!r}", file=self._shown)
        return decoder
