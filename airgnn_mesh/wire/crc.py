"""The CRC-32 every frame carries (zlib's values; zlib-ng computes them ~20x faster on 128 KB)."""

try:
    from zlib_ng.zlib_ng import crc32
except ImportError:  # pragma: no cover - the dependency is declared; the stdlib gives equal values
    from zlib import crc32

__all__ = ["crc32"]
