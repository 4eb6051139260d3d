"""mavcodec: the fast MAVLink 2 codec both sides of the wire use.

The ground station's links (:mod:`coordinator.link`) and the simulated vehicles
(:mod:`vehiclesim`) never import each other: the MAVLink wire is their contract. This package is
a codec, as pymavlink is for both; it holds no transport or task, reads the clock only through
signing's injectable wall clock, and imports only the standard library, numpy, pymavlink
(message definitions, CRC_EXTRA, its parser as the general path) and fastcrc (the CRC); an
import-linter contract and tests/mavcodec/test_imports.py keep it so.

- :mod:`mavcodec.crc` -- CRC-16/MCRF4XX (MAVLink's X.25 checksum) with CRC_EXTRA.
- :mod:`mavcodec.frame` -- the MAVLink 1/2 frame layout; one-frame pack.
- :mod:`mavcodec.messages` -- fixed-layout named tuples of the hot messages; one-frame decode.
- :mod:`mavcodec.parser` -- :class:`~mavcodec.parser.Codec`: a peer's datagram walk with
  pymavlink's robust parser as the fallback, counters, source and signing checks.
- :mod:`mavcodec.batch` -- numpy encoder of many frames at once.
- :mod:`mavcodec.signing` -- MAVLink 2 message signing (sign, verify, timestamps, streams).
"""
