"""Data sources (drivers) behind one small protocol, chosen by name from a registry.

The registry maps a name to a module and a class, and imports the module only when the source is
chosen (the way python-can's ``can/interfaces/__init__.py`` does): an optional driver (nidaqmx,
python-can's hardware back ends) costs nothing when it is not used. The protocol is in
:mod:`daq.sources.base`.
"""
from __future__ import annotations

import importlib
import inspect

from daq.sources.base import (
    FLAG_CLIPPED,
    FLAG_GAP_BEFORE,
    FLAG_OVERFLOW,
    SERIES,
    SIGNAL,
    BaseSource,
    ChannelInfo,
    RunRequest,
    SeriesChunk,
    Source,
    SourceBlock,
    SourceEvent,
    SourceOutput,
)
from rigsim.errors import ConfigError, DriverError

#: name -> (module, class)
SOURCES: dict[str, tuple[str, str]] = {
    "sim": ("daq.sources.sim", "SimSource"),
    "can": ("daq.sources.can", "CanSource"),
    "nidaqmx": ("daq.sources.nidaqmx", "NidaqmxSource"),
    "replay": ("daq.sources.replay", "ReplaySource"),
}

__all__ = [
    "FLAG_CLIPPED",
    "FLAG_GAP_BEFORE",
    "FLAG_OVERFLOW",
    "SERIES",
    "SIGNAL",
    "SOURCES",
    "BaseSource",
    "ChannelInfo",
    "RunRequest",
    "SeriesChunk",
    "Source",
    "SourceBlock",
    "SourceEvent",
    "SourceOutput",
    "get_source_class",
    "open_source",
]


def get_source_class(name: str) -> type:
    """The source class registered as ``name``, importing its module now."""
    try:
        module_name, class_name = SOURCES[name]
    except KeyError:
        raise ConfigError(f"unknown source {name!r}: choose one of "
                          f"{', '.join(sorted(SOURCES))}") from None
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise DriverError(f"source {name!r} is not available: {exc}") from None
    try:
        return getattr(module, class_name)
    except AttributeError:
        raise DriverError(f"source {name!r}: {module_name} has no class {class_name}") from None


def open_source(name: str, **config) -> Source:
    """An instance of the source ``name`` built from its keyword configuration.

    Options the class does not take are a :class:`ConfigError` naming them; ``None`` values are
    left out, so a class's own defaults (or its library's config files) apply.
    """
    cls = get_source_class(name)
    config = {key: value for key, value in config.items() if value is not None}
    parameters = inspect.signature(cls).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values())
    unknown = sorted(key for key in config if key not in parameters)
    if unknown and not takes_any:
        raise ConfigError(f"source {name!r} does not take the option(s) {', '.join(unknown)}")
    return cls(**config)
