"""How much memory a drive log may make the reader spend, whatever its headers claim."""

from __future__ import annotations

from dataclasses import dataclass

MIB = 1 << 20


@dataclass(frozen=True)
class ReadLimits:
    """Caps on what one log can make the reader allocate; raise them for unusual logs.

    Recorders write chunks of a few MB and cameras up to 8K (33 megapixels): the defaults leave
    room for those and refuse a chunk or an image that would take hundreds of MB.
    """

    max_chunk_bytes: int = 256 * MIB  # one chunk, decompressed
    max_image_pixels: int = 64 * MIB  # one decoded image, width x height
    cache_bytes: int = 256 * MIB  # decompressed chunks kept for random access, all together

    def __post_init__(self) -> None:
        for name in ("max_chunk_bytes", "max_image_pixels", "cache_bytes"):
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")

    @classmethod
    def from_megabytes(
        cls, chunk_mb: float | None = None, image_megapixels: float | None = None
    ) -> ReadLimits:
        """Limits from command-line style numbers (MiB and mebipixels); None keeps the default."""
        base = cls()
        chunk = int(chunk_mb * MIB) if chunk_mb is not None else base.max_chunk_bytes
        pixels = (
            int(image_megapixels * MIB) if image_megapixels is not None else base.max_image_pixels
        )
        return cls(chunk, pixels, max(base.cache_bytes, chunk))


DEFAULT_LIMITS = ReadLimits()
