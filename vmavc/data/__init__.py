"""Data: the HDF5 store of real episodes (schema in :mod:`vmavc.data.store`), the collector,
and the encoded latents."""

from vmavc.data.store import (
    FORMAT,
    SCHEMA_VERSION,
    Episode,
    EpisodeStore,
    EpisodeWriter,
    read_header,
    split_assignment,
)

__all__ = [
    "FORMAT",
    "SCHEMA_VERSION",
    "Episode",
    "EpisodeStore",
    "EpisodeWriter",
    "read_header",
    "split_assignment",
]
